"""Counter-based random streams: every draw is a pure function of (seed, stream, counter).

A stream is the SplitMix64 sequence that starts at a 64-bit key derived from a seed and a
stream name. Draw ``i`` of a stream is ``mix64(key + (i + 1)·φ)``, so a draw can be made for
many independent streams at once, in one vectorised NumPy call, and a stream's position is a
plain integer. That is what lets a member of a population draw exactly the numbers it would
draw alone, and lets a resumed run continue a stream without saving generator state.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence

import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MUL1 = np.uint64(0xBF58476D1CE4E5B9)
_MUL2 = np.uint64(0x94D049BB133111EB)
_TWO_PI = 2.0 * np.pi


def stream_key(seed: int, stream: str) -> np.uint64:
    """The 64-bit key of the stream named ``stream`` of ``seed``."""
    digest = hashlib.blake2b(f"ddrive/{int(seed)}/{stream}".encode(), digest_size=8).digest()
    return np.uint64(int.from_bytes(digest, "little"))


def stream_keys(seeds: Sequence[int] | np.ndarray, stream: str) -> np.ndarray:
    """Keys of one named stream for many seeds, shape (len(seeds),) uint64."""
    return np.array([stream_key(int(s), stream) for s in seeds], dtype=np.uint64)


def _mix64(z: np.ndarray) -> np.ndarray:
    z = (z ^ (z >> np.uint64(30))) * _MUL1
    z = (z ^ (z >> np.uint64(27))) * _MUL2
    return z ^ (z >> np.uint64(31))


def uniforms(keys: np.ndarray, counters: np.ndarray | int, n: int) -> np.ndarray:
    """Uniforms in [0, 1), shape (len(keys), n): draws ``counters·n … counters·n + n − 1`` of each stream.

    ``counters`` is one block index per stream (or one for all); block ``c`` of width ``n``
    holds draws ``c·n`` to ``c·n + n − 1``, so different widths must use different streams.
    """
    keys = np.asarray(keys, dtype=np.uint64)
    offsets = np.arange(1, n + 1, dtype=np.uint64)
    position = (np.uint64(int(counters) * n) + offsets)[None, :] if np.ndim(counters) == 0 else np.asarray(counters, dtype=np.uint64)[:, None] * np.uint64(n) + offsets[None, :]
    with np.errstate(over="ignore"):
        return _unit_floats(_mix64(keys[:, None] + position * _GOLDEN))


def _unit_floats(bits: np.ndarray) -> np.ndarray:
    """The top 53 bits of each 64-bit draw as a float in [0, 1)."""
    return (bits >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)


def normals(keys: np.ndarray, counters: np.ndarray | int, n: int) -> np.ndarray:
    """Standard normals, shape (len(keys), n), by Box–Muller on ``uniforms(keys, counters, 2·⌈n/2⌉)``."""
    return _box_muller(uniforms(keys, counters, 2 * ((n + 1) // 2)), n)


def _box_muller(u: np.ndarray, n: int) -> np.ndarray:
    """Normals [..., n] from uniforms [..., 2·⌈n/2⌉]: radii from the first half, angles from the second."""
    pairs = u.shape[-1] // 2
    radius = np.sqrt(-2.0 * np.log1p(-u[..., :pairs]))
    angle = _TWO_PI * u[..., pairs:]
    return np.concatenate([radius * np.cos(angle), radius * np.sin(angle)], axis=-1)[..., :n]


BlockFn = Callable[[np.ndarray, int, int, int], np.ndarray]
"""A function with ``numpy_uniform_blocks``'s arguments and bits (the native engine's is in C)."""


def numpy_uniform_blocks(keys: np.ndarray, first: int, count: int, n: int) -> np.ndarray:
    """``uniforms(keys, c, n)`` for the counters c = first … first + count − 1 at once, shape (count, len(keys), n), in NumPy."""
    keys = np.asarray(keys, dtype=np.uint64)
    position = (np.uint64(int(first) * n) + np.arange(1, count * n + 1, dtype=np.uint64)).reshape(count, 1, n)
    with np.errstate(over="ignore"):
        return _unit_floats(_mix64(keys[None, :, None] + position * _GOLDEN))


class StepDraws:
    """The draws of width ``n`` of many streams at consecutive counters (one counter a training
    step), made ``block`` counters at a time: ``at(c)`` is exactly ``uniforms(keys, c, n)``, or
    ``normals(keys, c, n)`` with ``normal``, at a fraction of the per-call cost. A pure cache: it
    holds no state that a resumed run would need. The arrays it returns are read-only views.
    Its uniforms are computed by ``blocks``: NumPy's, or a function with their bits (an engine's,
    handed to it by the trainer that owns the draws; nothing is set for the process)."""

    def __init__(self, keys: np.ndarray, n: int, normal: bool = False, block: int = 32, blocks: BlockFn = numpy_uniform_blocks) -> None:
        self.keys, self.n, self.normal, self.block = np.asarray(keys, dtype=np.uint64), n, normal, block
        self.blocks = blocks
        self._first, self._draws = 0, np.zeros((0, len(self.keys), n))

    def at(self, counter: int) -> np.ndarray:
        """The draws of every stream at ``counter``, shape (len(keys), n)."""
        offset = counter - self._first
        if not 0 <= offset < len(self._draws):
            self._first, offset = counter, 0
            if self.normal:
                self._draws = _box_muller(self.blocks(self.keys, counter, self.block, 2 * ((self.n + 1) // 2)), self.n)
            else:
                self._draws = self.blocks(self.keys, counter, self.block, self.n)
            self._draws.flags.writeable = False
        return self._draws[offset]
