"""The actor as a policy: the output head (scaled tanh or linear) and a NumPy-in, NumPy-out wrapper."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import torch

from ddrive.learn.networks import MLPLayout, forward
from ddrive.learn.replay import ACTION_DIM, OBS_DIM
from ddrive.sim.model import Profile

if TYPE_CHECKING:
    from ddrive.learn.config import TrainConfig


class ActorHead:
    """The actor's output activation per member: ``limits·tanh(z)`` (bounded) or ``z`` (paper)."""

    def __init__(self, configs: Sequence[TrainConfig]) -> None:
        bounded = [c.profile is Profile.BOUNDED for c in configs]
        limits = np.stack([c.robot.action_limits(c.input_type) if b else np.ones(ACTION_DIM) for c, b in zip(configs, bounded, strict=True)])
        self.scale = torch.from_numpy(limits.astype(np.float32))[:, None, :]
        self.all_bounded, self.any_bounded = all(bounded), any(bounded)
        self.bounded = torch.tensor(bounded)[:, None, None]

    def __call__(self, z: torch.Tensor) -> torch.Tensor:
        if self.all_bounded:
            return self.scale * torch.tanh(z)
        if not self.any_bounded:
            return z
        return torch.where(self.bounded, self.scale * torch.tanh(z), z)

    def backward(self, z: torch.Tensor, grad: torch.Tensor) -> torch.Tensor:
        """d loss/dz from d loss/d action."""
        if not self.any_bounded:
            return grad
        squashed = grad * self.scale * (1 - torch.tanh(z) ** 2)
        return squashed if self.all_bounded else torch.where(self.bounded, squashed, grad)


FEATURE_DIM = {"raw": OBS_DIM, "sincos": OBS_DIM + 1}
"""The networks' input width for each observation kind, from the state alone."""


def observation_dim(config: TrainConfig) -> int:
    """What the networks are given: the state [θ, x, y], then the last actions (each over its limit)."""
    return OBS_DIM + ACTION_DIM * config.last_actions


def feature_dim(config: TrainConfig) -> int:
    """The networks' input width: the state's features, then the last actions."""
    return FEATURE_DIM[config.observation] + ACTION_DIM * config.last_actions


def features(observations: torch.Tensor, observation: str) -> torch.Tensor:
    """What the networks see of observations [..., 3 + k] = [θ, x, y, …]: the observations
    themselves (raw) or [sin θ, cos θ, x, y, …] (sincos)."""
    if observation == "raw":
        return observations
    theta = observations[..., :1]
    return torch.cat([torch.sin(theta), torch.cos(theta), observations[..., 1:]], dim=-1)


def actor_layout(config: TrainConfig) -> MLPLayout:
    return MLPLayout((feature_dim(config), *config.actor_hidden, ACTION_DIM))


def critic_layout(config: TrainConfig) -> MLPLayout:
    return MLPLayout((feature_dim(config) + ACTION_DIM, *config.critic_hidden, 1))


class ActorPolicy:
    """Trained actors as one policy: states (R·n, 3) float64, run-major, → physical actions
    (R·n, 2) float64, computed in float32. With one actor, any number of states.

    An actor trained with ``last_actions`` also takes the actions it gave at its last calls:
    called once per control period, the policy remembers them itself, from zeros after
    ``reset()`` (a rollout resets it at its start). ``observe`` takes explicit observations
    (the state, then the last actions over their limits) and remembers nothing."""

    def __init__(self, configs: TrainConfig | Sequence[TrainConfig], arrays: dict[str, np.ndarray] | Sequence[dict[str, np.ndarray]]) -> None:
        torch.set_flush_denormal(True)  # as in training (see PopulationTrainer)
        configs = list(configs) if isinstance(configs, Sequence) else [configs]
        arrays = [arrays] if isinstance(arrays, dict) else list(arrays)
        layouts = {actor_layout(c) for c in configs}
        observations = {(c.observation, c.last_actions) for c in configs}
        if len(layouts) != 1 or len(observations) != 1:
            raise ValueError("actors of one policy must share their layer sizes and observation")
        self.observation, self.last_actions = observations.pop()
        self.layout = layouts.pop()
        self.flat = torch.stack([self.layout.from_named_arrays(a) for a in arrays])
        self.layers = self.layout.layers(self.flat)
        self.head = ActorHead(configs)
        self._memory: np.ndarray | None = None
        """[R·n, last_actions, 2] the last actions over their limits, newest first."""

    def reset(self) -> None:
        """Forget the last actions: the next call starts an episode."""
        self._memory = None

    def observe(self, observations: np.ndarray) -> np.ndarray:
        """Actions (R·n, 2) for observations (R·n, 3 + 2·last_actions), run-major."""
        n_runs = self.flat.shape[0]
        with torch.no_grad():
            x = torch.from_numpy(np.asarray(observations, dtype=np.float32)).reshape(n_runs, -1, OBS_DIM + ACTION_DIM * self.last_actions)
            z, _ = forward(self.layers, features(x, self.observation))
            return self.head(z).reshape(-1, 2).double().numpy()

    def observe_physical(self, inputs: np.ndarray) -> np.ndarray:
        """Actions for the inputs an exported model takes: the state, then the last actions in
        their physical units (divided by their scale here, as the memory of ``__call__`` holds them)."""
        inputs = np.asarray(inputs, dtype=np.float64)
        if not self.last_actions:
            return self.observe(inputs)
        runs = self.flat.shape[0]
        scale = np.tile(np.repeat(self.head.scale[:, 0, :].double().numpy(), len(inputs) // runs, axis=0), self.last_actions)
        return self.observe(np.column_stack([inputs[:, :OBS_DIM], inputs[:, OBS_DIM:] / scale]))

    def __call__(self, states: np.ndarray) -> np.ndarray:
        if not self.last_actions:
            return self.observe(states)
        states = np.asarray(states, dtype=np.float64)
        if self._memory is None or len(self._memory) != len(states):
            self._memory = np.zeros((len(states), self.last_actions, ACTION_DIM))
        actions = self.observe(np.concatenate([states, self._memory.reshape(len(states), -1)], axis=1))
        scale = np.repeat(self.head.scale[:, 0, :].double().numpy(), len(states) // self.flat.shape[0], axis=0)
        self._memory = np.concatenate([(actions / scale)[:, None, :], self._memory[:, :-1]], axis=1)
        return actions
