"""What the networks observe in training when it is more than the exact state.

With ``obs_noise_xy``/``obs_noise_theta`` each observation carries Gaussian noise, drawn per
control period from the member's own stream (``obs-noise``, counter = the training step): the
``ddrive.sim.perturbations.ObservationNoise`` a suite's ``obs-noise`` scenario of the same σ builds,
applied by the same code (``ddrive.sim.perturbations.observed``), from the member's stream instead
of the suite's per-test one. With ``last_actions`` = N the
observation also holds the last N actions the member commanded, each over its limit, newest
first, zeros at an episode's start: under latency they are what is still on its way to the
wheels. The replay memory stores these observations, so the critic and the actor learn from
what the actor will see.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ddrive import rng
from ddrive.learn.config import TrainConfig
from ddrive.sim.perturbations import OBS_NOISE_STREAM, ObservationNoise, observed

__all__ = ["OBS_NOISE_STREAM", "Observer"]

ACTION_DIM = 2  # as ddrive.learn.replay, which needs torch; the observer does not


class Observer:
    """Observations [P, 3 + 2N] of a population's states, and each member's last N actions."""

    def __init__(self, configs: Sequence[TrainConfig], scale: np.ndarray, blocks: rng.BlockFn = rng.numpy_uniform_blocks) -> None:
        self.n_last = configs[0].last_actions
        self.noise = [ObservationNoise(c.obs_noise_xy, c.obs_noise_theta) for c in configs]
        """Each member's noise (``ddrive.sim.perturbations``)."""
        self.sigma = np.stack([n.sigma for n in self.noise])
        """[P, 3]: each member's σ of θ, x and y."""
        self.noisy = any(n.active for n in self.noise)
        self.scale = np.asarray(scale, dtype=np.float64)
        """[P, 2]: each action's limit (1 where unbounded)."""
        self._draws = rng.StepDraws(rng.stream_keys([c.seed for c in configs], OBS_NOISE_STREAM), 3, normal=True, blocks=blocks)
        self.last = np.zeros((len(configs), self.n_last, ACTION_DIM))

    def observe(self, states: np.ndarray, step: int, last: np.ndarray | None = None) -> np.ndarray:
        """The observation of ``states`` at ``step`` (its noise draw), with these last actions."""
        seen = observed(states, self._draws.at(step), self.sigma) if self.noisy else states
        last = self.last if last is None else last
        return np.concatenate([seen, last.reshape(len(states), -1)], axis=1) if self.n_last else seen

    def after(self, actions: np.ndarray) -> np.ndarray:
        """The last actions once ``actions`` (P, 2) were commanded."""
        if not self.n_last:
            return self.last
        return np.concatenate([(actions / self.scale)[:, None, :], self.last[:, :-1]], axis=1)

    def commit(self, actions: np.ndarray, ended: np.ndarray) -> None:
        """Remember ``actions``; members whose episode ended start their next one with none."""
        self.last = self.after(actions)
        if self.n_last and len(ended):
            self.last[ended] = 0.0
