"""The replay memory of a population: one ring buffer [P, capacity, width] of float32 transitions."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from ddrive import rng

OBS_DIM = 3
ACTION_DIM = 2
WIDTH = 2 * OBS_DIM + ACTION_DIM + 2  # obs, action, reward, next obs, done (observations of the state alone)
REPLAY_STREAM = "replay"


class Batch(NamedTuple):
    """A minibatch per member, each [P, B, k]."""

    obs: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    next_obs: torch.Tensor
    done: torch.Tensor


class ReplayMemory:
    """Uniform replay of the last ``capacity`` transitions of each member, filled in lockstep.
    An observation is the state [θ, x, y], or wider with inputs such as the last actions."""

    def __init__(self, n_members: int, capacity: int, seeds: list[int], obs_dim: int = OBS_DIM) -> None:
        self.capacity = capacity
        self.obs_dim = obs_dim
        self.width = 2 * obs_dim + ACTION_DIM + 2
        self.data = torch.zeros(n_members, capacity, self.width)
        self.position = 0
        self.size = 0
        self._keys = rng.stream_keys(seeds, REPLAY_STREAM)
        self._draws: rng.StepDraws | None = None
        self._row_offsets = np.arange(n_members, dtype=np.int64)[:, None] * capacity

    def add(self, obs: np.ndarray, action: np.ndarray, reward: np.ndarray, next_obs: np.ndarray, done: np.ndarray) -> None:
        """Store one transition per member (arrays with a leading axis P)."""
        row = np.concatenate([obs, action, reward[:, None], next_obs, done[:, None]], axis=1)
        with np.errstate(over="ignore"):  # a diverging run overflows float32; the trainer flags it
            self.data[:, self.position] = torch.from_numpy(row.astype(np.float32))
        self.position = (self.position + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample_indices(self, batch_size: int, step: int) -> torch.Tensor:
        """Uniform indices [P, B] into the stored transitions, from each member's stream at ``step``."""
        if self._draws is None or self._draws.n != batch_size:
            self._draws = rng.StepDraws(self._keys, batch_size)
        u = self._draws.at(step)
        return torch.from_numpy((u * self.size).astype(np.int64))

    def sample(self, batch_size: int, step: int) -> Batch:
        flat = (self.sample_indices(batch_size, step).numpy() + self._row_offsets).reshape(-1)
        rows = self.data.view(-1, self.width).index_select(0, torch.from_numpy(flat)).view(-1, batch_size, self.width)
        o = self.obs_dim
        a, b, c = o, o + ACTION_DIM, o + ACTION_DIM + 1
        return Batch(rows[..., :a], rows[..., a:b], rows[..., b:c], rows[..., c : c + o], rows[..., c + o :])

    def member_rows(self, member: int) -> torch.Tensor:
        """The stored rows of one member, oldest first is not guaranteed: raw ring order [size, WIDTH]."""
        return self.data[member, : self.size].clone()

    def load_member_rows(self, member: int, rows: torch.Tensor, position: int, size: int) -> None:
        self.data[member, :size] = rows
        self.position, self.size = position, size
