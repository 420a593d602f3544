"""The engines that compute the gradient steps, and what each of them supports.

An engine is chosen once per run (``TrainConfig.engine``) and builds one ``Update``
(``ddrive.ddpg.update``). This module holds only each engine's declaration, with no torch
import, so a config is checked against its engine when it is made: ``refusal`` names the
first setting the engine cannot compute, and ``TrainConfig`` turns it into a ConfigError.

What "the same" means for two engines: they compute the same update, so every member agrees
with one independent float64 autograd reference within the tolerance ``tests/test_update.py``
states, after many updates on the same minibatches. They do not round alike (their products
sum in another order), so trained runs of two engines drift apart as two roundings of a
chaotic learner do: they are different runs, with different run ids.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ddrive.ddpg.config import TrainConfig


@dataclass(frozen=True)
class Engine:
    """One engine's declaration."""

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


ENGINES: dict[str, Engine] = {
    "torch": Engine("torch", "batched products over the population (the default)", td3=True),
    "native": Engine(
        "native", "each run's update in C, two to three times as fast; needs a C compiler (AVX-512, AVX2 or plain C, chosen from the CPU)",
        td3=True, hidden_multiple=16, hidden_max=64, layers_max=7,
    ),
}
"""Every engine by name; ``ddrive train --engine`` offers these."""
