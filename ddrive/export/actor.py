"""The deployable actor: weights, output scaling and limits, as plain NumPy, plus the parity check."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ddrive.ddpg.config import TrainConfig
from ddrive.ddpg.policy import actor_layout
from ddrive.errors import DDriveError
from ddrive.model import Profile, effective_limits

PARITY_TOLERANCE = 1e-5
"""Largest allowed |exported − torch| per action component, relative above magnitude 1."""


class ParityError(DDriveError):
    """An exported model disagrees with the torch actor: nothing is written."""

    exit_code = 7


@dataclass(frozen=True)
class DeployableActor:
    """What every export format is built from."""

    run_id: str
    config: TrainConfig
    weights: list[tuple[np.ndarray, np.ndarray]]
    """(W [in, out], b [out]) per layer, float32; ReLU between layers."""
    bounded: bool
    limits: np.ndarray
    """[2] float32: the symmetric action bound (inf for the paper profile)."""

    @property
    def sincos(self) -> bool:
        """The first layer takes [sin θ, cos θ, x, y], computed inside the export from [θ, x, y]."""
        return self.config.observation == "sincos"

    @classmethod
    def from_arrays(cls, run_id: str, config: TrainConfig, arrays: dict[str, np.ndarray]) -> "DeployableActor":
        layout = actor_layout(config)
        weights = [(arrays[f"l{i}.weight"].astype(np.float32), arrays[f"l{i}.bias"].astype(np.float32)) for i in range(layout.n_layers)]
        limits = effective_limits(config.input_type, config.profile, config.robot).astype(np.float32)
        return cls(run_id, config, weights, config.profile is Profile.BOUNDED, limits)

    @property
    def metadata(self) -> dict[str, str]:
        import json

        import ddrive

        c = self.config
        return {
            "ddrive_version": ddrive.__version__,
            "run_id": self.run_id,
            "input_type": c.input_type.value,
            "action_names": json.dumps(list(c.input_type.action_names)),
            "action_units": json.dumps(list(c.input_type.action_units)),
            "action_limits": json.dumps([float(v) if math.isfinite(v) else None for v in self.limits]),
            "state_layout": json.dumps(["theta (rad)", "x (m)", "y (m)"]),
            "profile": c.profile.value,
            "control_period_s": repr(c.robot.dt * c.action_repeat),
            "recipe": c.recipe,
            "observation": c.observation,
        }


def reference_float64(actor: DeployableActor, states: np.ndarray) -> np.ndarray:
    """The actor's weights evaluated in float64: the reference of the C export, which sums in double."""
    h = np.asarray(states, dtype=np.float64)
    if actor.sincos:
        h = np.column_stack([np.sin(h[:, 0]), np.cos(h[:, 0]), h[:, 1:]])
    for i, (w, b) in enumerate(actor.weights):
        h = h @ w.astype(np.float64) + b.astype(np.float64)
        if i < len(actor.weights) - 1:
            h = np.maximum(h, 0.0)
    if actor.bounded:
        limits = actor.limits.astype(np.float64)
        h = np.clip(limits * np.tanh(h), -limits, limits)
    return h


def parity_states(n: int = 12_000, seed: int = 0) -> np.ndarray:
    """States inside and outside the training range: θ in [−π, π] (the observation is always wrapped), half with x, y in [−1.2, 1.2], half in [−4, 4] (beyond the 2.5 m world edge)."""
    gen = np.random.default_rng(seed)
    inside = np.column_stack([gen.uniform(-np.pi, np.pi, n // 2), gen.uniform(-1.2, 1.2, n // 2), gen.uniform(-1.2, 1.2, n // 2)])
    outside = np.column_stack([gen.uniform(-np.pi, np.pi, n // 2), gen.uniform(-4, 4, n // 2), gen.uniform(-4, 4, n // 2)])
    extremes = np.array([[0, 0, 0], [np.pi, 2.5, 2.5], [-np.pi, -2.5, -2.5], [np.pi, 4, -4], [-np.pi, -4, 4]])
    return np.concatenate([inside, outside, extremes]).astype(np.float32)


def parity_error(exported: np.ndarray, reference: np.ndarray) -> float:
    """The largest |exported − reference|, relative where |reference| > 1."""
    scale = np.maximum(1.0, np.abs(reference))
    return float(np.max(np.abs(exported.astype(np.float64) - reference.astype(np.float64)) / scale))


def check_parity(name: str, exported: np.ndarray, reference: np.ndarray) -> float:
    error = parity_error(exported, reference)
    if not np.isfinite(error) or error > PARITY_TOLERANCE:
        raise ParityError(f"the {name} export differs from the torch actor by {error:.3g} (> {PARITY_TOLERANCE:g}); nothing was written")
    return error
