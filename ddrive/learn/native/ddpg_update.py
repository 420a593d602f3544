"""The native engine's update: each member's whole DDPG or TD3 step in C (``ddpg_update.c``).

``TrainConfig(engine="native")`` computes the same update as the torch engine
(``ddrive.learn.update``), with the same state (flat rows, Adam moments, replay, random
streams): both agree with one float64 autograd reference within the tolerance of
``tests/test_update.py``. They round differently (a member's products sum in another order),
so their runs are different runs. Within this engine, updates run one member at a time, out
of the core's caches, so a member learns bit for bit what it would learn alone.

The kernel is built once per vector path (``ddrive.learn.native.toolchain``), and its argument's
layout is checked against ``UpdateArgs`` when it is loaded (``ddrive.learn.native.structs``).
"""

from __future__ import annotations

import ctypes
import functools
from pathlib import Path

import numpy as np
import torch

from ddrive.learn.native.structs import UpdateArgs, check_layout
from ddrive.learn.native.toolchain import HERE, LAYOUT_HEADER, NativeEngineError, build_and_load, cached_path, isa_flags, runnable_isas, selected_isa
from ddrive.learn.optim import BETA1, BETA2
from ddrive.learn.update import step_on_copied_rows

SOURCES = (HERE / "ddpg_update.c", HERE / "simd.h", LAYOUT_HEADER)


def library(isa: str | None = None) -> ctypes.CDLL:
    """The compiled update of one path (default: ``selected_isa()``), built into the cache
    folder if it is not there yet, its ``UpdateArgs`` checked against ours."""
    return _library(isa or selected_isa())


@functools.cache
def _library(isa: str) -> ctypes.CDLL:
    if isa not in runnable_isas():
        raise NativeEngineError(f"this CPU cannot run the {isa} path of the native engine; it runs {', '.join(runnable_isas())}")
    lib = build_and_load(f"ddpg_update-{isa}", SOURCES, kernel_flags(isa))
    check_layout(UpdateArgs, lib, "ddrive_update_args_layout", SOURCES[0].name)
    lib.ddpg_update.argtypes = [ctypes.POINTER(UpdateArgs)]
    lib.ddpg_update.restype = ctypes.c_int
    lib.ddpg_scratch_floats.argtypes = [ctypes.POINTER(UpdateArgs)]
    lib.ddpg_scratch_floats.restype = ctypes.c_long
    lib.ddrive_isa.restype = ctypes.c_char_p
    assert lib.ddrive_isa().decode() == isa
    return lib


def library_path(compiler: str, isa: str | None = None) -> Path:
    """Where the kernel of one path (default: ``selected_isa()``) built with this compiler is cached."""
    isa = isa or selected_isa()
    return cached_path(compiler, f"ddpg_update-{isa}", SOURCES, kernel_flags(isa))


def kernel_flags(isa: str) -> tuple[str, ...]:
    """The compiler flags of one path's kernel."""
    # -fno-math-errno: sqrtf needs no errno check, so the generic path vectorizes it; no result changes.
    return (*isa_flags(isa), "-fno-math-errno", f"-DDDRIVE_ISA_{isa.upper()}")


def _address(t: torch.Tensor | None) -> int | None:
    """A contiguous float32 tensor's data address for the kernel (NULL for None); the tensor must stay alive."""
    if t is None:
        return None
    assert t.dtype == torch.float32 and t.is_contiguous()
    return t.data_ptr()


def _per_member(values: torch.Tensor, n_members: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """A per-member setting [P, 1, …] as a contiguous [P, k] array for the kernel."""
    return values.reshape(n_members, -1).to(dtype).contiguous()


INPUTS = ("obs", "action", "reward", "next_obs", "done")


def _rows(t: torch.Tensor) -> tuple[torch.Tensor, int]:
    """A [P, B, k] float32 input and the floats between its samples: the replay's rows as they
    are (a view with a wider stride), anything else made contiguous."""
    _, b, k = t.shape
    stride = t.stride(1)
    if t.dtype != torch.float32 or t.stride(2) != 1 or t.stride(0) != b * stride or stride < k:
        t = t.to(torch.float32).contiguous()
        stride = k
    return t, stride


class NativeUpdate:
    """``ddrive.learn.update.Update`` in C: binds a population's networks and per-member settings
    to the compiled kernel of the selected path, member by member. The networks are updated in
    place, so their addresses are bound once."""

    def __init__(self, nets, head, settings) -> None:
        self.lib = library()
        self.isa = self.lib.ddrive_isa().decode()
        self.nets, self.settings = nets, settings
        p = settings.n_members
        self.gamma, self.tau, self.clip, self.scale = (_per_member(x, p) for x in (settings.gamma, settings.tau, settings.clip, head.scale))
        self.target_noise, self.target_noise_clip = (_per_member(x, p) for x in (settings.target_noise, settings.target_noise_clip))
        self.bounded = _per_member(head.bounded, p, torch.uint8)
        self.actor_sizes = (ctypes.c_int * len(nets.actor_layout.sizes))(*nets.actor_layout.sizes)
        self.critic_sizes = (ctypes.c_int * len(nets.critic_layout.sizes))(*nets.critic_layout.sizes)
        self.critic_loss = torch.zeros(p)
        self.actor_loss = torch.zeros(p)
        self._critic_loss, self._actor_loss = self.critic_loss.numpy(), self.actor_loss.numpy()
        self._index, self._smoothing64 = np.zeros(p * settings.batch_size, dtype=np.int64), np.zeros((p, settings.batch_size * self.scale.shape[1]))
        self._index_address, self._smoothing64_address = self._index.ctypes.data, self._smoothing64.ctypes.data
        self.args = UpdateArgs(
            members=p, batch=settings.batch_size, features=settings.feature_dim, actions=self.scale.shape[1],
            actor_layers=len(self.actor_sizes) - 1, actor_sizes=self.actor_sizes, critic_layers=len(self.critic_sizes) - 1, critic_sizes=self.critic_sizes,
            critics=2 if settings.twin else 1,
            actor=_address(nets.actor), actor_target=_address(nets.actor_target), actor_m=_address(nets.actor_adam.m), actor_v=_address(nets.actor_adam.v),
            actor_stride=nets.actor.shape[1],
            critic=_address(nets.critic), critic_target=_address(nets.critic_target), critic_m=_address(nets.critic_adam.m), critic_v=_address(nets.critic_adam.v),
            critic_stride=nets.critic.shape[1],
            gamma=_address(self.gamma), tau=_address(self.tau), clip=_address(self.clip), scale=_address(self.scale),
            target_noise=_address(self.target_noise), target_noise_clip=_address(self.target_noise_clip), bounded=self.bounded.data_ptr(),
            beta1=BETA1, beta2=BETA2, eps=settings.eps, critic_loss=_address(self.critic_loss), actor_loss=_address(self.actor_loss),
        )
        self._args_ref = ctypes.byref(self.args)
        self.scratch = torch.empty(self.lib.ddpg_scratch_floats(self._args_ref))  # once, not a fresh mapping per call
        self.args.scratch, self.args.scratch_floats = self.scratch.data_ptr(), self.scratch.numel()

    def step(self, obs, action, reward, next_obs, done, smoothing_noise=None, actor_step=True, grads_out=None):
        """One step of every member's critics and, on actor steps, of its actor and targets, on
        its minibatch (each [P, B, k]; smoothing draws [P, B, 2] or None); returns the critic
        losses [P] and the actor losses [P] (None off actor steps). With ``grads_out`` (critic,
        actor), the unclipped gradients are written there too (for tests)."""
        s, args = self.settings, self.args
        assert obs.shape == (s.n_members, s.batch_size, s.feature_dim)
        keep = []  # the inputs' storage, alive until the kernel returns
        for name, tensor in zip(INPUTS, (obs, action, reward, next_obs, done), strict=True):
            rows, stride = _rows(tensor)
            keep.append(rows)
            setattr(args, name, rows.data_ptr())
            setattr(args, f"{name}_stride", stride)
        smoothing = None if smoothing_noise is None else smoothing_noise.to(torch.float32).contiguous()
        args.smoothing, args.index, args.smoothing64 = _address(smoothing), None, None
        return self._run(actor_step, grads_out)

    def step_on_replay(self, replay, rows, observation, smoothing_draws, actor_step):
        """``step`` reading each sample where it lies in the replay (``Update.step_on_replay``);
        the raw observations only (other features are computed in torch first)."""
        if observation != "raw":
            return step_on_copied_rows(self, replay, rows, observation, smoothing_draws, actor_step)
        args, width = self.args, replay.width
        assert replay.obs_dim == self.settings.feature_dim and replay.data.is_contiguous()
        base = replay.data.data_ptr()
        for name, (start, _) in zip(INPUTS, replay.columns(), strict=True):
            setattr(args, name, base + 4 * start)
            setattr(args, f"{name}_stride", width)
        np.copyto(self._index, rows)  # into buffers whose addresses are taken once
        args.index, args.smoothing = self._index_address, None
        args.smoothing64 = None
        if smoothing_draws is not None:
            np.copyto(self._smoothing64, smoothing_draws.reshape(self._smoothing64.shape))
            args.smoothing64 = self._smoothing64_address
        return self._run(actor_step, None)

    def _run(self, actor_step, grads_out):
        """The kernel on the inputs bound in ``self.args``, advancing the Adam clocks."""
        nets, s, args = self.nets, self.settings, self.args
        nets.critic_adam.t += 1
        if actor_step:
            nets.actor_adam.t += 1
        args.actor_update = int(actor_step)
        args.actor_step = _step_size(s.actor_lr, max(nets.actor_adam.t, 1))
        args.critic_step = _step_size(s.critic_lr, nets.critic_adam.t)
        critic_grad, actor_grad = (None, None) if grads_out is None else grads_out
        args.critic_grad_out, args.actor_grad_out = _address(critic_grad), _address(actor_grad)
        if self.lib.ddpg_update(self._args_ref) != 0:  # the inputs stay alive in the callers' frames
            raise MemoryError("the native update could not allocate its scratch memory")
        # copies in NumPy: a torch call costs more here, where the kernel has just left the caches cold
        return torch.from_numpy(self._critic_loss.copy()), (torch.from_numpy(self._actor_loss.copy()) if actor_step else None)


def _step_size(lr: float, t: int) -> float:
    """Keras Adam's step at update t: lr·sqrt(1 − β₂ᵗ)/(1 − β₁ᵗ)."""
    return lr * (1 - BETA2**t) ** 0.5 / (1 - BETA1**t)
