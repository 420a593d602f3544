"""The deployable actor: weights, heading wrap, output scaling and limits as plain NumPy, and
the per-state parity measure every export format is held to."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

from ddrive.errors import DDriveError
from ddrive.learn.config import TrainConfig
from ddrive.learn.policy import actor_layout
from ddrive.sim.model import Profile, effective_limits

PARITY_TOLERANCE = 1e-5
"""The parity floor: |exported − exact| per action component may always reach this, relative
above magnitude 1. Where float32 itself cannot resolve it, the allowance is the float32
rounding bound of that state instead (``allowed_error``)."""

UNIT_ROUNDOFF = 2.0**-24
"""u of float32: a correctly rounded operation is within a relative u of the exact result."""
ELEMENTARY_ULPS = 8
"""Assumed accuracy of float32 tanh, sin and cos in the runtimes (torch, onnxruntime, libm):
within this many ulps, an ulp taken as 2u·|value|; each is 1–3 of them in practice (onnxruntime
1.32's tanh on AVX2: 2.7, i.e. 5.5 ulps of float32; checked by tests/test_export.py)."""

CONTRACT_VERSION = 2
"""The exported models' input/output contract (ONNX ``model_version``): 1 took θ as given;
2 wraps any real θ to [−π, π) inside the model."""

PI = math.pi
TWO_PI = 2.0 * math.pi
PI_FLOAT32 = float(np.float32(math.pi))
"""float32(π) = 3.1415927 > π: a heading the environment wraps to [−π, π) can still round to
it in float32, so the models leave |θ| ≤ float32(π) as it is and wrap only beyond it."""


class ExportRefusedError(DDriveError):
    """An exported model would mislead its user (it disagrees with the torch actor): nothing is written."""

    exit_code = 7


ParityError = ExportRefusedError
"""The name of the refusal before the export checked more than parity."""


def wrap_heading(states: np.ndarray) -> np.ndarray:
    """float32 states with θ folded into [−π, π) the way every exported model does it, in float64:
    θ − 2π·floor((θ + π)/2π) where |θ| > float32(π), θ itself elsewhere."""
    out = np.asarray(states, dtype=np.float32).astype(np.float64)
    theta = out[:, 0]
    wrapped = theta - TWO_PI * np.floor((theta + PI) / TWO_PI)
    out[:, 0] = np.where(np.abs(theta) > PI_FLOAT32, wrapped, theta)
    return out.astype(np.float32)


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
    best_step: int | None = None
    """The step of the run's best actor of its evaluation during training, if this is that one (None: its last)."""

    @property
    def sincos(self) -> bool:
        """The first layer takes [sin θ, cos θ, x, y], computed inside the export from [θ, x, y]."""
        return self.config.observation == "sincos"

    @property
    def last_actions(self) -> int:
        """The actions of the last calls the model also takes (0: the state alone)."""
        return self.config.last_actions

    @property
    def input_dim(self) -> int:
        """3 for [θ, x, y]; with last actions, 3 + 2·last_actions."""
        return 3 + 2 * self.last_actions

    @property
    def last_action_scale(self) -> np.ndarray:
        """[2] float32: what a last action is divided by before the network sees it, as in training."""
        return (self.limits if self.bounded else np.ones(2)).astype(np.float32)

    def input_layout(self) -> list[str]:
        """The model's input, column by column."""
        names = [f"{n} ({u})" for n, u in zip(self.config.input_type.action_names, self.config.input_type.action_units, strict=True)]
        last = [f"last action {k + 1}: {name}" for k in range(self.last_actions) for name in names]
        return ["theta (rad)", "x (m)", "y (m)", *last]

    @property
    def control_period(self) -> float:
        """Seconds between two calls of the model; its action is held in between (as in training)."""
        return self.config.robot.dt * self.config.action_repeat

    @classmethod
    def from_arrays(cls, run_id: str, config: TrainConfig, arrays: dict[str, np.ndarray], best_step: int | None = None) -> DeployableActor:
        layout = actor_layout(config)
        weights = [(arrays[f"l{i}.weight"].astype(np.float32), arrays[f"l{i}.bias"].astype(np.float32)) for i in range(layout.n_layers)]
        limits = effective_limits(config.input_type, config.profile, config.robot).astype(np.float32)
        return cls(run_id, config, weights, config.profile is Profile.BOUNDED, limits, best_step)

    @property
    def metadata(self) -> dict[str, str]:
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
            "heading": "any real angle: the model wraps theta to [-pi, pi) itself (contract 2)",
            "profile": c.profile.value,
            "control_period_s": repr(self.control_period),
            "recipe": c.recipe,
            "observation": c.observation,
            "robot": json.dumps({"wheel_radius_m": c.robot.wheel_radius, "half_track_m": c.robot.half_track, "dt_s": c.robot.dt}),
        } | self._extra_metadata()

    def _extra_metadata(self) -> dict[str, str]:
        """What only some actors have, so that the others' exports stay as they were: a named
        robot and the last-action inputs."""
        c, extra = self.config, {}
        if c.robot_preset != "paper":
            extra["robot_preset"] = c.robot_preset
            extra["robot_limits"] = json.dumps({"v_max_m_s": c.robot.v_max, "omega_max_rad_s": c.robot.omega_max, "wheel_speed_max_rad_s": float(c.robot.action_limits(c.input_type)[0]) if c.input_type.value == "Omega" else None})
        if self.last_actions:
            extra["last_actions"] = str(self.last_actions)
            extra["input_layout"] = json.dumps(self.input_layout())
        if c.spawn.value != "circle":
            extra["spawn"] = c.spawn.value
        if self.best_step is not None:
            extra["actor"] = f"best of the evaluation during training, at step {self.best_step}"
        return extra

    def contract(self) -> str:
        """The model's input and output contract in words: units, wrapping, limits, timing."""
        c = self.config
        names = ", ".join(f"{n} ({u})" for n, u in zip(c.input_type.action_names, c.input_type.action_units, strict=True))
        if self.bounded:
            limits = f"bounded: |{c.input_type.action_names[0]}| <= {self.limits[0]:.6g}, |{c.input_type.action_names[1]}| <= {self.limits[1]:.6g}, scaled and clipped inside"
        else:
            limits = "unbounded (profile paper): the linear actor's output as in training"
        if self.last_actions:
            inputs = (
                f"Input 'observation': float32 [batch, {self.input_dim}] = [theta (rad), x (m), y (m)], the robot's pose in the goal frame "
                "(the goal is theta = x = y = 0; theta may be any real angle, it is wrapped to [-pi, pi) inside), "
                f"then the actions this model returned at its last {self.last_actions} calls, newest first, each as [{names}] "
                "(zeros at the start of a run). "
            )
        else:
            inputs = (
                "Input 'state': float32 [batch, 3] = [theta (rad), x (m), y (m)], the robot's pose in the goal frame "
                "(the goal is theta = x = y = 0); theta may be any real angle, it is wrapped to [-pi, pi) inside. "
            )
        robot = "" if c.robot_preset == "paper" else f"Trained for the {c.robot_preset} robot. "
        which = "" if self.best_step is None else f"its best actor of the evaluation during training, at step {self.best_step}; "
        return (
            f"ddrive actor of run {self.run_id} ({which}recipe {c.recipe}, input type {c.input_type.value}). {robot}"
            + inputs +
            f"Output 'action': float32 [batch, 2] = [{names}], the physical command; {limits}. "
            f"Call it every {self.control_period:g} s and hold its action until the next call "
            f"(it was trained with a control period of {c.action_repeat} x {c.robot.dt:g} s)."
        )


def _network_input(actor: DeployableActor, inputs: np.ndarray) -> np.ndarray:
    """The first layer's input in float64: the wrapped state's features, then the last actions over their scale."""
    h = wrap_heading(inputs).astype(np.float64)
    if actor.last_actions:
        h = np.column_stack([h[:, :3], h[:, 3:] / np.tile(actor.last_action_scale.astype(np.float64), actor.last_actions)])
    if actor.sincos:
        h = np.column_stack([np.sin(h[:, 0]), np.cos(h[:, 0]), h[:, 1:]])
    return h


def reference_float64(actor: DeployableActor, states: np.ndarray) -> np.ndarray:
    """The actor's weights evaluated in float64 on the wrapped states (with last actions: the
    model's whole input): the reference of the C export, which sums in double."""
    h = _network_input(actor, states)
    for i, (w, b) in enumerate(actor.weights):
        h = h @ w.astype(np.float64) + b.astype(np.float64)
        if i < len(actor.weights) - 1:
            h = np.maximum(h, 0.0)
    if actor.bounded:
        limits = actor.limits.astype(np.float64)
        h = np.clip(limits * np.tanh(h), -limits, limits)
    return h


def _gamma(k: int) -> float:
    """γ_k = k·u/(1 − k·u): the relative error bound of k float32 operations in a row (Higham)."""
    return k * UNIT_ROUNDOFF / (1 - k * UNIT_ROUNDOFF)


def rounding_bound(actor: DeployableActor, states: np.ndarray) -> np.ndarray:
    """A bound (n, 2) on |a32 − a| for ANY float32 evaluation of the actor, whatever its order of
    summation, with or without fused multiply-adds: a forward error analysis in float64.

    A dot product of n terms plus a bias is within δ = γ_{n+1}·(|W|ᵀ|h| + |b|) of its exact
    value (Higham, *Accuracy and Stability of Numerical Algorithms*, §3.1); tanh, sin and cos
    are within ELEMENTARY_ULPS ulps. Each layer's δ reaches the action through the network's
    Jacobian at the state, so the bound is Σ_l |J_l|·δ_l. A ReLU whose input is within the
    layer's worst-case error of 0 counts as open, and tanh's slope is taken at the least
    saturated point within that error, so the bound holds at the kinks too. Two correct
    float32 models of the same weights differ by less than twice this; a different model
    differs by more.
    """
    ulp = 2 * UNIT_ROUNDOFF  # one ulp, relative to the value, at most
    h = _network_input(actor, states)
    feature_error = np.zeros_like(h)
    if actor.sincos:
        feature_error[:, :2] = ELEMENTARY_ULPS * ulp * np.abs(h[:, :2])
    if actor.last_actions:  # one correctly rounded division each
        feature_error[:, -2 * actor.last_actions :] = UNIT_ROUNDOFF * np.abs(h[:, -2 * actor.last_actions :])
    worst = feature_error  # the |W|-propagated worst case, for the kinks
    local, opened = [], []
    for i, (w, b) in enumerate(actor.weights):
        w64, b64 = w.astype(np.float64), b.astype(np.float64)
        delta = _gamma(w.shape[0] + 1) * ((np.abs(h) + worst) @ np.abs(w64) + np.abs(b64))
        worst = worst @ np.abs(w64) + delta
        local.append(delta)
        h = h @ w64 + b64
        if i < len(actor.weights) - 1:
            opened.append((h > -worst).astype(np.float64))
            h = np.maximum(h, 0.0)
    if actor.bounded:
        limits = actor.limits.astype(np.float64)
        slope = limits * (1.0 - np.tanh(np.maximum(np.abs(h) - worst, 0.0)) ** 2)
        squashed = np.abs(np.tanh(h))
        head = limits * (ELEMENTARY_ULPS * ulp * squashed) + UNIT_ROUNDOFF * limits * squashed
    else:
        slope, head = np.ones_like(h), np.zeros_like(h)
    jacobian = slope[:, :, None] * np.eye(h.shape[1])  # d action / d output layer, (n, 2, 2)
    bound = np.einsum("nij,nj->ni", np.abs(jacobian), local[-1]) + head
    for i in range(len(actor.weights) - 2, -1, -1):
        jacobian = np.einsum("nij,kj->nik", jacobian, actor.weights[i + 1][0].astype(np.float64)) * opened[i][:, None, :]
        bound += np.einsum("nij,nj->ni", np.abs(jacobian), local[i])
    jacobian = np.einsum("nij,kj->nik", jacobian, actor.weights[0][0].astype(np.float64))
    bound += np.einsum("nij,nj->ni", np.abs(jacobian), feature_error)
    return bound + 1e-30  # denormals flushed to zero (ddrive's actor does) add less than this


def allowed_error(actor: DeployableActor, states: np.ndarray, exact: np.ndarray) -> np.ndarray:
    """The largest |exported − exact| accepted per state and component (n, 2): the parity floor
    PARITY_TOLERANCE·max(1, |exact|), or the float32 rounding bound where that is larger."""
    return np.maximum(PARITY_TOLERANCE * np.maximum(1.0, np.abs(exact)), rounding_bound(actor, states))


def parity_states(n: int = 12_000, seed: int = 0, actor: DeployableActor | None = None) -> np.ndarray:
    """States inside and outside the training range: θ in [−π, π], half with x, y in [−1.2, 1.2],
    half in [−4, 4] (beyond the 2.5 m world edge), and the corners. For an actor with last
    actions, each state also gets last actions up to 1.2 times each limit (3 where unbounded)."""
    gen = np.random.default_rng(seed)
    inside = np.column_stack([gen.uniform(-np.pi, np.pi, n // 2), gen.uniform(-1.2, 1.2, n // 2), gen.uniform(-1.2, 1.2, n // 2)])
    outside = np.column_stack([gen.uniform(-np.pi, np.pi, n // 2), gen.uniform(-4, 4, n // 2), gen.uniform(-4, 4, n // 2)])
    extremes = np.array([[0, 0, 0], [np.pi, 2.5, 2.5], [-np.pi, -2.5, -2.5], [np.pi, 4, -4], [-np.pi, -4, 4]])
    states = np.concatenate([inside, outside, extremes])
    if actor is not None and actor.last_actions:
        reach = np.tile(np.where(np.isfinite(actor.limits), 1.2 * actor.limits, 3.0), actor.last_actions)
        states = np.column_stack([states, gen.uniform(-1, 1, (len(states), len(reach))) * reach])
    return states.astype(np.float32)


HEADING_TURNS = (-2, -1, 1, 2, 16)
"""Whole turns added to headings to check the models' wrap: θ ± 2π, θ ± 4π and an odometry
yaw after 16 turns."""


def unwrapped_heading_states(states: np.ndarray) -> np.ndarray:
    """``states`` with θ + 2πk for every k of HEADING_TURNS, float32 as a caller would pass them."""
    states = np.asarray(states, dtype=np.float64)
    turned = [np.column_stack([states[:, 0] + TWO_PI * k, states[:, 1:]]) for k in HEADING_TURNS]
    return np.concatenate(turned).astype(np.float32)


def parity_error(exported: np.ndarray, reference: np.ndarray) -> float:
    """The largest |exported − reference|, relative where |reference| > 1."""
    if len(reference) == 0:
        return 0.0
    scale = np.maximum(1.0, np.abs(reference))
    return float(np.max(np.abs(exported.astype(np.float64) - reference.astype(np.float64)) / scale))


def allowance_used(exported: np.ndarray, exact: np.ndarray, allowed: np.ndarray) -> float:
    """max |exported − exact| / allowed: at most 1 passes."""
    if len(exact) == 0:
        return 0.0
    used = np.abs(exported.astype(np.float64) - exact) / allowed
    return float(np.max(np.where(np.isfinite(used), used, np.inf)))
