"""The native engine: each member's whole DDPG update in C (``ddpg_update.c``), built on first use.

``TrainConfig(engine="native")`` trains the same algorithm as the torch engine, with the
same state (flat rows, Adam moments, replay, random streams). Only the rounding differs:
a member's products are summed in another order. Its updates run one member at a time,
out of the core's caches, so a member learns bit for bit what it would learn alone.

The shared library is compiled with the system's C compiler into a cache folder: the
first of ``$DDRIVE_NATIVE_CACHE``, ``$XDG_CACHE_HOME/ddrive`` and ``~/.cache/ddrive``. It is
compiled once per source and compiler, and written atomically, so concurrent sweeps may
build it at once. It needs an x86-64 CPU with AVX-512.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import torch

from ddrive.ddpg.optim import BETA1, BETA2
from ddrive.errors import ConfigError

SOURCE = Path(__file__).with_name("ddpg_update.c")
CFLAGS = ("-O3", "-mavx512f", "-mfma", "-ffp-contract=off", "-fPIC", "-shared")


class NativeEngineError(ConfigError):
    """The native engine cannot run here (no AVX-512, no C compiler, a failed build)."""


def cache_dir() -> Path:
    if os.environ.get("DDRIVE_NATIVE_CACHE"):
        return Path(os.environ["DDRIVE_NATIVE_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "ddrive"


@functools.cache
def library() -> ctypes.CDLL:
    """The compiled update, built into the cache folder if it is not there yet."""
    if torch.backends.cpu.get_cpu_capability() != "AVX512":
        raise NativeEngineError(
            f"the native engine needs a CPU with AVX-512; this one offers {torch.backends.cpu.get_cpu_capability()}. Use --engine torch"
        )
    compiler = _compiler()
    path = library_path(compiler)
    if not path.is_file():
        _build(compiler, path)
    try:
        lib = ctypes.CDLL(str(path))
    except OSError:  # a damaged cache file: build it again
        _build(compiler, path)
        lib = ctypes.CDLL(str(path))
    lib.ddpg_update.restype = ctypes.c_int
    return lib


def unavailable_reason() -> str | None:
    """Why the native engine cannot run here, or None if it can (building the kernel if needed)."""
    try:
        library()
    except NativeEngineError as error:
        return str(error)
    return None


def _compiler() -> str:
    compiler = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if not compiler or not shutil.which(compiler):
        raise NativeEngineError("the native engine needs a C compiler (cc or gcc, or $CC) to build its kernel once; use --engine torch")
    return compiler


def library_path(compiler: str) -> Path:
    """Where the kernel built from this source with this compiler and these flags is cached."""
    version = subprocess.run([compiler, "--version"], capture_output=True, text=True, check=False).stdout.splitlines()[:1]
    digest = hashlib.sha256(SOURCE.read_bytes() + repr((CFLAGS, version)).encode()).hexdigest()[:16]
    return cache_dir() / f"ddpg_update-{digest}.so"


def _build(compiler: str, path: Path) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handle, temp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        os.close(handle)
    except OSError as error:
        raise NativeEngineError(f"cannot write the native kernel to {path.parent}: {error.strerror}; set DDRIVE_NATIVE_CACHE") from error
    try:
        done = subprocess.run([compiler, *CFLAGS, "-o", temp, str(SOURCE), "-lm"], capture_output=True, text=True, check=False)
        if done.returncode != 0:
            raise NativeEngineError(f"building the native kernel with {compiler} failed: {done.stderr.strip()[:500]}")
        os.replace(temp, path)
    finally:
        Path(temp).unlink(missing_ok=True)


def _pointer(t: torch.Tensor) -> ctypes.c_void_p:
    return ctypes.c_void_p(t.data_ptr())


def _per_member(values: torch.Tensor, n_members: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """A per-member setting [P, 1, …] as a contiguous [P, k] array for the kernel."""
    return values.reshape(n_members, -1).to(dtype).contiguous()


class NativeUpdate:
    """Binds a population's networks and per-member settings to the compiled update."""

    def __init__(self, nets, n_members: int, gamma: torch.Tensor, tau: torch.Tensor, clip: torch.Tensor, scale: torch.Tensor, bounded: torch.Tensor,
                 actor_lr: float, critic_lr: float, eps: float) -> None:
        self.lib = library()
        self.nets = nets
        self.gamma, self.tau, self.clip, self.scale = (_per_member(x, n_members) for x in (gamma, tau, clip, scale))
        self.bounded = _per_member(bounded, n_members, torch.uint8)
        self.actor_lr, self.critic_lr, self.eps = actor_lr, critic_lr, eps
        self.actor_sizes = (ctypes.c_int * len(nets.actor_layout.sizes))(*nets.actor_layout.sizes)
        self.critic_sizes = (ctypes.c_int * len(nets.critic_layout.sizes))(*nets.critic_layout.sizes)
        self.critic_loss = torch.zeros(n_members)
        self.actor_loss = torch.zeros(n_members)

    def step(self, obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor, next_obs: torch.Tensor, done: torch.Tensor,
             grads_out: tuple[torch.Tensor, torch.Tensor] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """One critic and one actor step of every member on its minibatch (each [P, B, k]);
        returns the critic and actor losses [P]. With ``grads_out`` (critic, actor), the
        unclipped gradients are written there too (for tests)."""
        nets = self.nets
        p, b, f = obs.shape
        inputs = [t.contiguous() for t in (obs, action, reward, next_obs, done)]
        nets.critic_adam.t += 1
        nets.actor_adam.t += 1
        critic_step = _step_size(self.critic_lr, nets.critic_adam.t)
        actor_step = _step_size(self.actor_lr, nets.actor_adam.t)
        critic_grad, actor_grad = (None, None) if grads_out is None else grads_out
        status = self.lib.ddpg_update(
            p, b, f, action.shape[2],
            len(self.actor_sizes) - 1, self.actor_sizes, len(self.critic_sizes) - 1, self.critic_sizes,
            *(_pointer(t) for t in inputs),
            _pointer(nets.actor), _pointer(nets.actor_target), _pointer(nets.actor_adam.m), _pointer(nets.actor_adam.v), ctypes.c_long(nets.actor.shape[1]),
            _pointer(nets.critic), _pointer(nets.critic_target), _pointer(nets.critic_adam.m), _pointer(nets.critic_adam.v), ctypes.c_long(nets.critic.shape[1]),
            _pointer(self.gamma), _pointer(self.tau), _pointer(self.clip), _pointer(self.scale), _pointer(self.bounded),
            ctypes.c_float(BETA1), ctypes.c_float(BETA2), ctypes.c_float(actor_step), ctypes.c_float(critic_step), ctypes.c_float(self.eps),
            _pointer(self.critic_loss), _pointer(self.actor_loss),
            _pointer(critic_grad) if critic_grad is not None else None, _pointer(actor_grad) if actor_grad is not None else None,
        )
        if status != 0:
            raise MemoryError("the native update could not allocate its scratch memory")
        return self.critic_loss.clone(), self.actor_loss.clone()


def _step_size(lr: float, t: int) -> float:
    """Keras Adam's step at update t: lr·sqrt(1 − β₂ᵗ)/(1 − β₁ᵗ)."""
    return lr * (1 - BETA2**t) ** 0.5 / (1 - BETA1**t)
