"""Exploration noise with linear annealing, batched over a population (keras-rl semantics, SPEC §3).

Gaussian white noise: ``ε_n = μ + σ_n·z``. Ornstein–Uhlenbeck:
``x ← x + θ(μ − x)·dt + σ_n·sqrt(dt)·z``, restarted at every episode from ``N(μ, σ_n)``.
Both anneal ``σ_n = σ·max(floor, 1 − n/n_anneal)`` over the run's global step ``n`` (the
paper's floor is 0). Every draw
comes from the member's own counter-based stream (``ddrive.rng``): the step draw of step ``n``
and the restart draw of episode ``e`` are pure functions of (seed, n) and (seed, e).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from ddrive import rng
from ddrive.errors import choice_error

STEP_STREAM = "noise-step"
RESET_STREAM = "noise-reset"


class NoiseKind(StrEnum):
    GAUSSIAN = "gaussian"
    OU = "ou"

    @classmethod
    def parse(cls, value: str | NoiseKind) -> NoiseKind:
        try:
            return cls(str(value).lower() if not isinstance(value, NoiseKind) else value)
        except ValueError:
            raise choice_error("noise", value, [k.value for k in cls]) from None


DEFAULT_SIGMA = {NoiseKind.GAUSSIAN: 1.0, NoiseKind.OU: 0.5}


@dataclass(frozen=True)
class NoiseParams:
    """One member's noise process."""

    kind: NoiseKind = NoiseKind.GAUSSIAN
    sigma: float = 1.0
    theta: float = 3.0
    mu: float = 0.0
    dt: float = 0.01
    anneal_steps: int = 800
    floor: float = 0.0
    """σ never anneals below floor·σ (0: the noise vanishes)."""
    scale: tuple[float, ...] = (1.0, 1.0)
    """σ of each action component is σ·scale[i] (the relative-noise switch scales by the action limits)."""


SIGMA_BLOCK = 64
"""Annealed σ are computed this many steps at a time (elementwise, so with the same bits)."""


def annealed_sigma(sigma: np.ndarray, anneal_steps: np.ndarray, step: int | np.ndarray, floor: np.ndarray | float = 0.0) -> np.ndarray:
    """σ_n = σ·max(floor, 1 − n/n_anneal); with n_anneal = 0 the noise is at its floor from the start.
    ``step`` may be an array of steps, broadcast against the members' arrays."""
    fraction = np.where(anneal_steps > 0, 1.0 - step / np.maximum(anneal_steps, 1), 0.0)
    return sigma * np.maximum(floor, fraction)


class BatchedNoise:
    """The noise processes of P members, each drawing from its own streams."""

    def __init__(self, params: Sequence[NoiseParams], seeds: Sequence[int], action_dim: int = 2, blocks: rng.BlockFn = rng.numpy_uniform_blocks) -> None:
        self.action_dim = action_dim
        self.is_ou = np.array([p.kind is NoiseKind.OU for p in params])
        self.sigma = np.array([p.sigma for p in params], dtype=float)[:, None] * np.array([p.scale for p in params], dtype=float)
        self.theta = np.array([p.theta for p in params], dtype=float)[:, None]
        self.mu = np.array([p.mu for p in params], dtype=float)[:, None]
        self.dt = np.array([p.dt for p in params], dtype=float)[:, None]
        self.anneal_steps = np.array([p.anneal_steps for p in params], dtype=float)[:, None]
        self.floor = np.array([p.floor for p in params], dtype=float)[:, None]
        self._step_draws = rng.StepDraws(rng.stream_keys(seeds, STEP_STREAM), action_dim, normal=True, blocks=blocks)
        self._reset_keys = rng.stream_keys(seeds, RESET_STREAM)
        self.ou_state = np.zeros((len(params), action_dim))
        self._settled: tuple[int, np.ndarray] | None = None
        self._anneal_end = float(self.anneal_steps.max())
        self._annealing: tuple[int, np.ndarray] = (0, np.zeros((0, len(params), action_dim)))
        """σ_n of consecutive steps while annealing (first step, [steps, P, action_dim]): a pure cache."""

    def sigma_at(self, step: int) -> np.ndarray:
        """σ_n of every member and action component, (P, action_dim)."""
        if self._settled is not None and step >= self._settled[0]:
            return self._settled[1]
        if step >= self._anneal_end:  # every member at its floor from here on: σ stays as it is
            sigma = annealed_sigma(self.sigma, self.anneal_steps, step, self.floor)
            self._settled = (step, sigma)
            sigma.flags.writeable = False
            return sigma
        first, block = self._annealing
        if not 0 <= step - first < len(block):  # the next SIGMA_BLOCK steps at once, each element as alone
            first = step
            block = annealed_sigma(self.sigma, self.anneal_steps, np.arange(first, first + SIGMA_BLOCK, dtype=np.float64)[:, None, None], self.floor)
            block.flags.writeable = False
            self._annealing = (first, block)
        return block[step - first]

    def restart(self, members: np.ndarray, episodes: np.ndarray, step: int) -> None:
        """Restart the OU state of ``members`` for their episode ``episodes`` at global step ``step``."""
        if not self.is_ou.any() or len(members) == 0:
            return
        z = rng.normals(self._reset_keys[members], episodes, self.action_dim)
        sigma = self.sigma_at(step)[members]
        restarted = self.mu[members] + sigma * z
        self.ou_state[members] = np.where(self.is_ou[members, None], restarted, self.ou_state[members])

    def sample(self, step: int) -> np.ndarray:
        """The noise of global step ``step``, (P, action_dim); advances the OU state."""
        z = self._step_draws.at(step)
        sigma = self.sigma_at(step)
        gaussian = self.mu + sigma * z
        if not self.is_ou.any():
            return gaussian
        ou = self.ou_state + self.theta * (self.mu - self.ou_state) * self.dt + sigma * np.sqrt(self.dt) * z
        self.ou_state = np.where(self.is_ou[:, None], ou, self.ou_state)
        return np.where(self.is_ou[:, None], ou, gaussian)
