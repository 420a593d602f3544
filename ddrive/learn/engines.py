"""The engines that compute a population's training: each declared once, as one object.

An engine is chosen once per run (``TrainConfig.engine``) and resolved here, by its name, into
an ``Engine``; nothing else compares an engine's name. The trainer asks its engine for
everything the engine decides (``Engine.build``: the gradient step, the actor's action, the
held control periods and the uniform draws, as one ``EngineParts``), and the training and
sweep commands ask it to get ready before they open a run (``Engine.prepare``). What is built
belongs to the one population it is built for: training with an engine leaves the rest of the
process as it was.

This module imports neither torch nor C (its methods import them when called), so a config
is checked against its engine when it is made: ``refusal`` names the first setting the
engine cannot compute, and ``TrainConfig`` turns it into a ConfigError.

What "the same" means for two engines: they compute the same update, so every member agrees
with one independent float64 autograd reference within the tolerance ``tests/test_update.py``
states, after many updates on the same minibatches. They do not round alike (their products
sum in another order), so trained runs of two engines drift apart as two roundings of a
chaotic learner do: they are different runs, with different run ids. Everything else an engine
computes (actions, held periods, draws) has exactly the bits of the torch engine's.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

    from ddrive.learn.config import TrainConfig
    from ddrive.learn.policy import ActorHead
    from ddrive.learn.update import Networks, Update, UpdateSettings
    from ddrive.rng import BlockFn
    from ddrive.sim.env import BatchedDiffDrive, HeldPeriodLoop

DEFAULT_ENGINE = "torch"
"""The engine of a config that names none, and of every run from before engines existed."""


@dataclass(frozen=True)
class EngineParts:
    """Everything an engine computes for one population, built once for it (``Engine.build``)."""

    update: Update
    """The gradient step of every member (``ddrive.learn.update.Update``)."""
    act: Callable[[np.ndarray], np.ndarray] | None
    """Every member's action for observations [P, k] (float64) → [P, 2], without noise, or
    None: the trainer's torch actor."""
    held_period_loop: HeldPeriodLoop | None
    """The environment's held control periods (``ddrive.sim.env.HeldPeriodLoop``), or None: NumPy's."""
    uniform_blocks: BlockFn
    """What computes the population's uniform draws (the trainer hands it to its noise, replay,
    observer and smoothing draws): NumPy's ``ddrive.rng.numpy_uniform_blocks`` or a function with its bits."""


@dataclass(frozen=True)
class Engine:
    """One engine's declaration: what it supports, and how it builds its parts."""

    name: str
    summary: str
    """One line for --help."""
    td3: bool
    """Twin critics, policy delay and target-policy smoothing."""
    hidden_multiple: int = 1
    """Every hidden width must be a multiple of this …"""
    hidden_max: int | None = None
    """… and at most this (None: any width)."""
    layers_max: int | None = None
    """The most hidden layers per network (None: any number)."""
    input_max: int | None = None
    """The widest input of a network, the critic's features and action included (None: any)."""

    def refusal(self, config: TrainConfig) -> str | None:
        """Why this engine cannot train ``config``, or None."""
        if not self.td3 and (config.twin_critics or config.policy_delay != 1 or config.target_noise != 0):
            return f"the {self.name} engine trains DDPG only (no twin critics, policy delay or target noise, so no td3 switch); use engine torch"
        for name in ("actor_hidden", "critic_hidden"):
            sizes = getattr(config, name)
            too_many = self.layers_max is not None and len(sizes) > self.layers_max
            bad_width = any(h % self.hidden_multiple or (self.hidden_max is not None and h > self.hidden_max) for h in sizes)
            if too_many or bad_width:
                widths = ", ".join(str(w) for w in range(self.hidden_multiple, (self.hidden_max or 0) + 1, self.hidden_multiple))
                return f"the {self.name} engine needs 1 to {self.layers_max} hidden layers of {widths} units; {name} is {list(sizes)}. Use engine torch"
        return None

    @property
    def run_id_prefix(self) -> str:
        """What a run's id starts with: nothing for the default engine (the ids from before
        engines existed), ``name-`` for any other."""
        return "" if self.name == DEFAULT_ENGINE else f"{self.name}-"

    def prepare(self) -> None:
        """Get ready to train here (build and check what the engine runs), or raise a
        ConfigError that says why it cannot, before any run is opened."""

    def unavailable_reason(self) -> str | None:
        """Why this engine cannot train here, or None if it can."""
        return None

    def build(self, nets: Networks, head: ActorHead, settings: UpdateSettings, env: BatchedDiffDrive, observation: str) -> EngineParts:
        """Everything this engine computes for one population: its networks and settings, its
        environment and what its networks observe (``TrainConfig.observation``)."""
        raise NotImplementedError


@dataclass(frozen=True)
class TorchEngine(Engine):
    """The population batched through torch; NumPy steps the environment and draws."""

    def build(self, nets: Networks, head: ActorHead, settings: UpdateSettings, env: BatchedDiffDrive, observation: str) -> EngineParts:
        from ddrive.learn.update import TorchUpdate
        from ddrive.rng import numpy_uniform_blocks

        return EngineParts(TorchUpdate(nets, head, settings), act=None, held_period_loop=None, uniform_blocks=numpy_uniform_blocks)


@dataclass(frozen=True)
class NativeEngine(Engine):
    """Each member's update in C (``ddrive.learn.native``), and in C with the torch engine's
    bits, each checked on a probe before it is used: the actor's action, whole held control
    periods and the uniform draws."""

    def prepare(self) -> None:
        from ddrive.learn.native.engine import prepare

        prepare()

    def unavailable_reason(self) -> str | None:
        from ddrive.learn.native.engine import unavailable_reason

        return unavailable_reason()

    def build(self, nets: Networks, head: ActorHead, settings: UpdateSettings, env: BatchedDiffDrive, observation: str) -> EngineParts:
        from ddrive.learn.native.act import actor_for
        from ddrive.learn.native.ddpg_update import NativeUpdate
        from ddrive.learn.native.held import loop_for
        from ddrive.learn.native.uniforms import checked_uniform_blocks

        actor = actor_for(nets.actor, nets.actor_layers, nets.actor_layout.sizes, head, observation)
        return EngineParts(
            NativeUpdate(nets, head, settings), act=None if actor is None else actor.action, held_period_loop=loop_for(env),
            uniform_blocks=checked_uniform_blocks(),
        )


ENGINES: dict[str, Engine] = {
    "torch": TorchEngine("torch", "batched products over the population (the default)", td3=True),
    "native": NativeEngine(
        "native", "each run's update in C, two to three times as fast; needs a C compiler (AVX-512, AVX2 or plain C, chosen from the CPU)",
        td3=True, hidden_multiple=16, hidden_max=64, layers_max=7, input_max=64,
    ),
}
"""Every engine by name; ``ddrive train --engine`` offers these."""


def prepare_engines(names: Iterable[str]) -> None:
    """Get every engine of these names ready (``Engine.prepare``), each once."""
    for name in dict.fromkeys(names):
        ENGINES[name].prepare()


def label_suffix(name: str | None) -> str:
    """A run's engine as the reports label it: nothing for the default engine (or none
    recorded), ``@name`` for any other, known here or not."""
    return "" if name in (None, DEFAULT_ENGINE) else f"@{name}"
