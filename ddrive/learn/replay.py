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

    def __init__(self, n_members: int, capacity: int, seeds: list[int], obs_dim: int = OBS_DIM, blocks: rng.BlockFn = rng.numpy_uniform_blocks) -> None:
        self.blocks = blocks
        """What computes the sampling's uniforms (NumPy's, or an engine's with its bits)."""
        self.capacity = capacity
        self.obs_dim = obs_dim
        self.width = 2 * obs_dim + ACTION_DIM + 2
        self.data = torch.zeros(n_members, capacity, self.width)
        self._rows = self.data.numpy()  # the same memory, written by add
        self.position = 0
        self.size = 0
        self._keys = rng.stream_keys(seeds, REPLAY_STREAM)
        self._draws: rng.StepDraws | None = None
        self._row_offsets = np.arange(n_members, dtype=np.int64)[:, None] * capacity

    def add(self, obs: np.ndarray, action: np.ndarray, reward: np.ndarray, next_obs: np.ndarray, done: np.ndarray) -> None:
        """Store one transition per member (arrays with a leading axis P)."""
        with np.errstate(over="ignore", invalid="ignore"):  # a diverging run overflows float32; the trainer flags it
            # straight into the slot, rounded float64 → float32 as astype rounds
            np.concatenate([obs, action, reward[:, None], next_obs, done[:, None]], axis=1, out=self._rows[:, self.position], casting="same_kind")
        self.position = (self.position + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample_indices(self, batch_size: int, step: int) -> torch.Tensor:
        """Uniform indices [P, B] into the stored transitions, from each member's stream at ``step``."""
        return torch.from_numpy(self._indices(batch_size, step))

    def _indices(self, batch_size: int, step: int) -> np.ndarray:
        if self._draws is None or self._draws.n != batch_size:
            self._draws = rng.StepDraws(self._keys, batch_size, blocks=self.blocks)
        return (self._draws.at(step) * self.size).astype(np.int64)

    def sample(self, batch_size: int, step: int) -> Batch:
        return self.batch(self.sample_rows(batch_size, step), batch_size)

    def sample_rows(self, batch_size: int, step: int) -> np.ndarray:
        """The minibatch of ``sample_indices`` as row numbers of ``data`` viewed as [P·capacity,
        width]: [P·B] int64, member by member."""
        return (self._indices(batch_size, step) + self._row_offsets).reshape(-1)

    def batch(self, rows: np.ndarray, batch_size: int) -> Batch:
        """The transitions at ``rows`` (from ``sample_rows``), copied out as a Batch."""
        picked = self.data.view(-1, self.width).index_select(0, torch.from_numpy(rows)).view(-1, batch_size, self.width)
        return Batch(*(picked[..., start:stop] for start, stop in self.columns()))

    def columns(self) -> list[tuple[int, int]]:
        """Where each field of a Batch lies in a row: obs, action, reward, next obs, done."""
        o = self.obs_dim
        a, b, c = o, o + ACTION_DIM, o + ACTION_DIM + 1
        return [(0, a), (a, b), (b, c), (c, c + o), (c + o, self.width)]

    def member_rows(self, member: int) -> torch.Tensor:
        """The stored rows of one member, oldest first is not guaranteed: raw ring order [size, WIDTH]."""
        return self.data[member, : self.size].clone()

    def load_member_rows(self, member: int, rows: torch.Tensor, position: int, size: int) -> None:
        self.data[member, :size] = rows
        self.position, self.size = position, size
