"""The native engine's action step: the actor on one observation per member in C (``act.c``).

``act.c`` computes torch's bits for small layers (one row times W with in·out < 400, which
torch's bmm runs as a plain loop). Whether this torch does so is checked, not assumed: before
the C actor is used, ``actor_for`` runs it and torch on the population's own networks over a
probe of observations and compares every bit. If anything differs, or a layer is too large,
or the features are not the raw observations, the trainer keeps torch's actor. Either way the
run is the same run.
"""

from __future__ import annotations

import ctypes
import functools
import logging

import numpy as np
import torch

from ddrive.learn.native.toolchain import HERE, build_and_load
from ddrive.learn.networks import Layers, forward
from ddrive.learn.policy import ActorHead

log = logging.getLogger("ddrive")
SOURCE = HERE / "act.c"
PLAIN_LOOP_LIMIT = 400
"""torch's bmm runs its plain loop below this many multiply-adds per output row (in·out)."""
PROBE_ROUNDS = 24


@functools.cache
def library() -> ctypes.CDLL:
    """The compiled action step."""
    lib = build_and_load("act", (SOURCE,), ())
    lib.ddrive_act.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(ctypes.c_int), ctypes.c_void_p, ctypes.c_long, ctypes.c_void_p, ctypes.c_void_p]
    lib.ddrive_act.restype = ctypes.c_int
    return lib


class NativeActor:
    """Every member's actor on observations [P, k] (float64), reading the flat actor rows in
    place: ``linear`` gives its output z, ``action`` the action after the head."""

    def __init__(self, actor: torch.Tensor, sizes: tuple[int, ...], head: ActorHead) -> None:
        assert actor.dtype == torch.float32 and actor.is_contiguous()
        self.lib, self.actor, self.head = library(), actor, head
        self.n_members, self.layers = actor.shape[0], len(sizes) - 1
        self.sizes = (ctypes.c_int * len(sizes))(*sizes)
        self.z, self.tanh_z = torch.empty(self.n_members, 1, sizes[-1]), torch.empty(self.n_members, 1, sizes[-1])
        self._z, self._tanh_z, self._scale = self.z.numpy()[:, 0, :], self.tanh_z.numpy()[:, 0, :], head.scale.numpy()[:, 0, :]
        self._obs = np.empty((self.n_members, sizes[0]))
        self._addresses = (self.actor.data_ptr(), self.actor.shape[1], self._obs.ctypes.data, self._z.ctypes.data)

    def linear(self, observations: np.ndarray) -> torch.Tensor:
        """z [P, 1, A], a fresh tensor."""
        self._run(observations)
        return self.z.clone()

    def action(self, observations: np.ndarray) -> np.ndarray:
        """The head's action [P, A] in float64, as ``head(z)`` rounds it: torch's tanh, then the
        float32 product with the limits (IEEE's one rounding in NumPy as in torch)."""
        self._run(observations)
        if self.head.all_bounded:
            torch.tanh(self.z, out=self.tanh_z)
            return (self._scale * self._tanh_z).astype(np.float64)
        if not self.head.any_bounded:
            return self._z.astype(np.float64)
        return self.head(self.z)[:, 0, :].double().numpy()

    def _run(self, observations: np.ndarray) -> None:
        np.copyto(self._obs, observations)  # into the buffer whose address the call passes
        actor, stride, obs, z = self._addresses
        status = self.lib.ddrive_act(self.n_members, self.layers, self.sizes, actor, stride, obs, z)
        assert status == 0


def actor_for(actor: torch.Tensor, layers: Layers, sizes: tuple[int, ...], head: ActorHead, observation: str) -> NativeActor | None:
    """The C actor for these networks, or None (keep torch's) where it would not give torch's bits."""
    if observation != "raw" or any(a * b >= PLAIN_LOOP_LIMIT for a, b in zip(sizes[:-1], sizes[1:], strict=True)):
        return None
    native = NativeActor(actor, sizes, head)
    reason = _mismatch(native, layers)
    if reason is not None:
        log.warning("the native engine acts with torch: its C actor %s on this machine", reason)
        return None
    return native


def _mismatch(native: NativeActor, layers: Layers) -> str | None:
    """Why the C actor differs from torch's on a probe of observations, or None if it agrees bit for bit."""
    gen = np.random.default_rng(20261215)
    for round_ in range(PROBE_ROUNDS):
        spread = (0.01, 1.0, 10.0)[round_ % 3]
        obs = gen.normal(0.0, spread, (native.n_members, native.sizes[0]))
        with torch.no_grad():
            expected, _ = forward(layers, torch.from_numpy(obs.astype(np.float32))[:, None, :])
            action = native.head(expected)[:, 0, :].double().numpy()
        if expected.numpy().tobytes() != native.linear(obs).numpy().tobytes():
            return f"gave another linear output than torch in round {round_} of the probe"
        if action.tobytes() != native.action(obs).tobytes():
            return f"gave another action than torch's head in round {round_} of the probe"
    return None
