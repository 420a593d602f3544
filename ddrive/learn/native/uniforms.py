"""The native engine's random draws: ``ddrive.rng.numpy_uniform_blocks`` in C (``uniforms.c``).

The draws are integer arithmetic and one exact conversion, so C computes NumPy's bits; that
is still checked on a probe before ``checked_uniform_blocks`` hands the C function to a
population (``ddrive.learn.engines.EngineParts``), whose trainer hands it to each of its
draws. The normals built on them stay in NumPy (its log1p is its own).
"""

from __future__ import annotations

import ctypes
import functools
import logging

import numpy as np

from ddrive import rng
from ddrive.learn.native.toolchain import HERE, build_and_load

log = logging.getLogger("ddrive")
SOURCE = HERE / "uniforms.c"


@functools.cache
def library() -> ctypes.CDLL:
    """The compiled draws."""
    lib = build_and_load("uniforms", (SOURCE,), ())
    lib.ddrive_uniform_blocks.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_uint64, ctypes.c_int, ctypes.c_int, ctypes.c_void_p]
    lib.ddrive_uniform_blocks.restype = None
    return lib


def uniform_blocks(keys: np.ndarray, first: int, count: int, n: int) -> np.ndarray:
    """``ddrive.rng.numpy_uniform_blocks``, computed in C."""
    keys = np.ascontiguousarray(keys, dtype=np.uint64)
    out = np.empty((count, len(keys), n))
    library().ddrive_uniform_blocks(keys.ctypes.data, len(keys), int(first), count, n, out.ctypes.data)
    return out


def checked_uniform_blocks() -> rng.BlockFn:
    """The C draws if they give NumPy's bits here, else NumPy's (and a warning, once)."""
    return uniform_blocks if _agrees_with_numpy() else rng.numpy_uniform_blocks


@functools.cache
def _agrees_with_numpy() -> bool:
    keys = rng.stream_keys(range(5), "probe")
    for first, count, n in ((0, 3, 1), (7, 32, 64), (2**40 + 3, 4, 6), (123_456, 1, 2)):
        if uniform_blocks(keys, first, count, n).tobytes() != rng.numpy_uniform_blocks(keys, first, count, n).tobytes():
            log.warning("the native engine draws with NumPy: its C draws differ from NumPy's on this machine")
            return False
    return True
