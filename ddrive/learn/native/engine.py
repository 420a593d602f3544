"""The native engine made ready on this machine: everything it builds, checked before a run starts."""

from __future__ import annotations

from ddrive.learn.native import act, ddpg_update, held, toolchain, uniforms
from ddrive.learn.native.toolchain import NativeEngineError


def prepare() -> None:
    """Build (or find) everything the engine runs here: the update of the selected path, the
    held-action loop, the actor's action and the uniform draws, and check the loop and the
    draws against NumPy; raises NativeEngineError if it cannot. Changes nothing else."""
    ddpg_update.library()
    held.loop_agrees_with_numpy()
    act.library()
    uniforms.checked_uniform_blocks()


def unavailable_reason() -> str | None:
    """Why the native engine cannot run here, or None if it can (building the kernel if needed)."""
    try:
        ddpg_update.library()
    except NativeEngineError as error:
        return str(error)
    return None


def clear_caches() -> None:
    """Forget the loaded libraries, the checks and the CPU probe (for tests that change the environment)."""
    for cached in (ddpg_update._library, toolchain._cpu_bits, held.library, held._mismatch, act.library, uniforms.library, uniforms._agrees_with_numpy):
        cached.cache_clear()
