"""The actor as a policy: the output head (scaled tanh or linear) and a NumPy-in, NumPy-out wrapper."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from ddrive.ddpg.config import TrainConfig
from ddrive.ddpg.networks import MLPLayout, forward
from ddrive.ddpg.replay import ACTION_DIM, OBS_DIM
from ddrive.model import Profile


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
"""The networks' input width for each observation kind."""


def features(states: torch.Tensor, observation: str) -> torch.Tensor:
    """What the networks see of states [..., 3] = [θ, x, y]: the states themselves (raw) or
    [sin θ, cos θ, x, y] (sincos)."""
    if observation == "raw":
        return states
    theta = states[..., :1]
    return torch.cat([torch.sin(theta), torch.cos(theta), states[..., 1:]], dim=-1)


def actor_layout(config: TrainConfig) -> MLPLayout:
    return MLPLayout((FEATURE_DIM[config.observation], *config.actor_hidden, ACTION_DIM))


def critic_layout(config: TrainConfig) -> MLPLayout:
    return MLPLayout((FEATURE_DIM[config.observation] + ACTION_DIM, *config.critic_hidden, 1))


class ActorPolicy:
    """Trained actors as one policy: states (R·n, 3) float64, run-major, → physical actions
    (R·n, 2) float64, computed in float32. With one actor, any number of states."""

    def __init__(self, configs: TrainConfig | Sequence[TrainConfig], arrays: dict[str, np.ndarray] | Sequence[dict[str, np.ndarray]]) -> None:
        torch.set_flush_denormal(True)  # as in training (see PopulationTrainer)
        configs = [configs] if isinstance(configs, TrainConfig) else list(configs)
        arrays = [arrays] if isinstance(arrays, dict) else list(arrays)
        layouts = {actor_layout(c) for c in configs}
        observations = {c.observation for c in configs}
        if len(layouts) != 1 or len(observations) != 1:
            raise ValueError("actors of one policy must share their layer sizes and observation")
        self.observation = observations.pop()
        self.layout = layouts.pop()
        self.flat = torch.stack([self.layout.from_named_arrays(a) for a in arrays])
        self.layers = self.layout.layers(self.flat)
        self.head = ActorHead(configs)

    def __call__(self, states: np.ndarray) -> np.ndarray:
        n_runs = self.flat.shape[0]
        with torch.no_grad():
            x = torch.from_numpy(np.asarray(states, dtype=np.float32)).reshape(n_runs, -1, 3)
            z, _ = forward(self.layers, features(x, self.observation))
            return self.head(z).reshape(-1, 2).double().numpy()
