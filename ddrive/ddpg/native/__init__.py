"""The native engine: each member's whole DDPG update in C (``ddpg_update.c``), built on first use.

``TrainConfig(engine="native")`` computes the same update as the torch engine
(``ddrive.ddpg.update``), with the same state (flat rows, Adam moments, replay, random
streams): both agree with one float64 autograd reference within the tolerance of
``tests/test_update.py``. They round differently (a member's products sum in another order),
so their runs are different runs. Within this engine, updates run one member at a time, out
of the core's caches, so a member learns bit for bit what it would learn alone.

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
    lib.ddpg_update.argtypes = [ctypes.POINTER(UpdateArgs)]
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


_float_p = ctypes.POINTER(ctypes.c_float)


class UpdateArgs(ctypes.Structure):
    """``UpdateArgs`` of ``ddpg_update.c``, field for field: the one argument of the kernel.

    Pointers are to contiguous float32 arrays (the flags to uint8); rows of a network hold
    one member each, ``*_stride`` floats apart. The gradient outputs may be NULL."""

    _fields_ = [
        ("members", ctypes.c_int), ("batch", ctypes.c_int), ("features", ctypes.c_int), ("actions", ctypes.c_int),
        ("actor_layers", ctypes.c_int), ("actor_sizes", ctypes.POINTER(ctypes.c_int)),
        ("critic_layers", ctypes.c_int), ("critic_sizes", ctypes.POINTER(ctypes.c_int)),
        ("obs", _float_p), ("action", _float_p), ("reward", _float_p), ("next_obs", _float_p), ("done", _float_p),
        ("actor", _float_p), ("actor_target", _float_p), ("actor_m", _float_p), ("actor_v", _float_p), ("actor_stride", ctypes.c_long),
        ("critic", _float_p), ("critic_target", _float_p), ("critic_m", _float_p), ("critic_v", _float_p), ("critic_stride", ctypes.c_long),
        ("gamma", _float_p), ("tau", _float_p), ("clip", _float_p), ("scale", _float_p), ("bounded", ctypes.POINTER(ctypes.c_ubyte)),
        ("beta1", ctypes.c_float), ("beta2", ctypes.c_float), ("actor_step", ctypes.c_float), ("critic_step", ctypes.c_float), ("eps", ctypes.c_float),
        ("critic_loss", _float_p), ("actor_loss", _float_p), ("critic_grad_out", _float_p), ("actor_grad_out", _float_p),
    ]


def _floats(t: torch.Tensor | None):
    """A float32 tensor's data as the kernel's pointer (NULL for None); the tensor must stay alive."""
    if t is None:
        return None
    assert t.dtype == torch.float32 and t.is_contiguous()
    return ctypes.cast(t.data_ptr(), _float_p)


def _per_member(values: torch.Tensor, n_members: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """A per-member setting [P, 1, …] as a contiguous [P, k] array for the kernel."""
    return values.reshape(n_members, -1).to(dtype).contiguous()


class NativeUpdate:
    """``ddrive.ddpg.update.Update`` in C: binds a population's networks and per-member settings
    to the compiled kernel, member by member."""

    def __init__(self, nets, head, settings) -> None:
        self.lib = library()
        self.nets, self.settings = nets, settings
        p = settings.n_members
        self.gamma, self.tau, self.clip, self.scale = (_per_member(x, p) for x in (settings.gamma, settings.tau, settings.clip, head.scale))
        self.bounded = _per_member(head.bounded, p, torch.uint8)
        self.actor_sizes = (ctypes.c_int * len(nets.actor_layout.sizes))(*nets.actor_layout.sizes)
        self.critic_sizes = (ctypes.c_int * len(nets.critic_layout.sizes))(*nets.critic_layout.sizes)
        self.critic_loss = torch.zeros(p)
        self.actor_loss = torch.zeros(p)

    def step(self, obs, action, reward, next_obs, done, smoothing_noise=None, actor_step=True, grads_out=None):
        """One critic and one actor step of every member on its minibatch (each [P, B, k]);
        returns the critic and actor losses [P]. With ``grads_out`` (critic, actor), the
        unclipped gradients are written there too (for tests)."""
        if smoothing_noise is not None or not actor_step:
            raise ConfigError("the native engine trains DDPG only: no target smoothing or policy delay")
        nets, s = self.nets, self.settings
        inputs = [t.contiguous() for t in (obs, action, reward, next_obs, done)]
        nets.critic_adam.t += 1
        nets.actor_adam.t += 1
        critic_grad, actor_grad = (None, None) if grads_out is None else grads_out
        p, b, f = obs.shape
        args = UpdateArgs(
            p, b, f, action.shape[2],
            len(self.actor_sizes) - 1, self.actor_sizes, len(self.critic_sizes) - 1, self.critic_sizes,
            *(_floats(t) for t in inputs),
            _floats(nets.actor), _floats(nets.actor_target), _floats(nets.actor_adam.m), _floats(nets.actor_adam.v), nets.actor.shape[1],
            _floats(nets.critic), _floats(nets.critic_target), _floats(nets.critic_adam.m), _floats(nets.critic_adam.v), nets.critic.shape[1],
            _floats(self.gamma), _floats(self.tau), _floats(self.clip), _floats(self.scale), ctypes.cast(self.bounded.data_ptr(), ctypes.POINTER(ctypes.c_ubyte)),
            BETA1, BETA2, _step_size(s.actor_lr, nets.actor_adam.t), _step_size(s.critic_lr, nets.critic_adam.t), s.eps,
            _floats(self.critic_loss), _floats(self.actor_loss), _floats(critic_grad), _floats(actor_grad),
        )
        if self.lib.ddpg_update(ctypes.byref(args)) != 0:
            raise MemoryError("the native update could not allocate its scratch memory")
        return self.critic_loss.clone(), self.actor_loss.clone()


def _step_size(lr: float, t: int) -> float:
    """Keras Adam's step at update t: lr·sqrt(1 − β₂ᵗ)/(1 − β₁ᵗ)."""
    return lr * (1 - BETA2**t) ** 0.5 / (1 - BETA1**t)
