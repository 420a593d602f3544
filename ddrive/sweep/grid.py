"""The experiment grid of SPEC §4, its deterministic order, and shards for job arrays."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from typing import Any

from ddrive.errors import ConfigError
from ddrive.learn.config import TrainConfig
from ddrive.learn.noise import NoiseKind
from ddrive.learn.recipes import canonical_name, recipe_fields
from ddrive.sim.model import InputType, Profile
from ddrive.sim.rewards import COSTS, DELTAS, check_cost, check_delta

MAX_RUNS = 100_000
"""The largest grid one sweep may have (its run list is built in memory; the paper's has 384)."""
MAX_FIRST_SEED = 10**9
"""The largest first seed of a sweep (a run's seed is at most 2^63 − 1; this keeps any grid within it)."""


@dataclass(frozen=True)
class SweepSpec:
    """The axes of a sweep; every combination is one run. ``--paper`` is the default grid."""

    inputs: tuple[InputType, ...] = (InputType.U, InputType.OMEGA)
    costs: tuple[str, ...] = tuple(COSTS)
    noises: tuple[NoiseKind, ...] = (NoiseKind.GAUSSIAN, NoiseKind.OU)
    deltas: tuple[float, ...] = DELTAS
    seeds: int = 4
    """How many seeds of each configuration (from ``first_seed``)."""
    steps: int = 160_000
    profile: Profile = Profile.BOUNDED
    overrides: dict[str, Any] = field(default_factory=dict)
    """Further TrainConfig fields shared by every run (for example ``timeout_terminal``); they
    take precedence over the recipes' switches."""
    recipes: tuple[str, ...] = ("paper",)
    """Recipes (``ddrive.learn.recipes``): an axis like the others, outermost."""
    first_seed: int = 0
    """The seeds are first_seed … first_seed + seeds − 1: seeds 10–19, say, to judge a recipe on
    seeds that took no part in choosing it."""

    def __post_init__(self) -> None:
        set_ = lambda name, value: object.__setattr__(self, name, value)  # noqa: E731
        set_("inputs", _unique("input", tuple(InputType.parse(i) for i in self.inputs)))
        set_("costs", _unique("cost", tuple(check_cost(c) for c in self.costs)))
        set_("noises", _unique("noise", tuple(NoiseKind.parse(n) for n in self.noises)))
        set_("deltas", _unique("delta", tuple(check_delta(d) for d in self.deltas)))
        set_("profile", Profile.parse(self.profile))
        set_("recipes", _unique("recipe", tuple(canonical_name(r) for r in self.recipes)))
        if isinstance(self.seeds, bool) or not isinstance(self.seeds, int) or self.seeds < 1:
            raise ConfigError(f"seeds must be an integer >= 1, got {self.seeds!r}")
        if isinstance(self.first_seed, bool) or not isinstance(self.first_seed, int) or not 0 <= self.first_seed <= MAX_FIRST_SEED:
            raise ConfigError(f"first_seed must be a whole number from 0 to {MAX_FIRST_SEED:,}, got {self.first_seed!r}")
        if self.size > MAX_RUNS:
            raise ConfigError(f"the grid has {self.size:,} runs, more than {MAX_RUNS:,}; split it into several sweeps (fewer seeds or axes)")
        fixed = {"input_type", "cost", "noise", "delta", "seed", "steps", "profile", "recipe"}
        if fixed & set(self.overrides):
            raise ConfigError(f"overrides may not set the sweep's axes: {sorted(fixed & set(self.overrides))}")
        self.configs()  # validates steps and overrides

    @property
    def size(self) -> int:
        """The number of runs of the grid, without building it."""
        return len(self.recipes) * len(self.inputs) * len(self.costs) * len(self.noises) * len(self.deltas) * self.seeds

    def robots(self) -> list[Any]:
        """The robots (``DiffDriveParams``) of the grid's runs, each once: only a recipe or the overrides set one."""
        return list(dict.fromkeys(
            TrainConfig(input_type=self.inputs[0], cost=self.costs[0], noise=self.noises[0], delta=self.deltas[0], seed=0, steps=self.steps,
                        profile=self.profile, **(recipe_fields(r) | self.overrides)).robot
            for r in self.recipes
        ))

    def configs(self) -> list[TrainConfig]:
        """Every run of the grid, ordered by recipe, input, cost, noise, δ, seed."""
        return [
            TrainConfig(input_type=i, cost=c, noise=n, delta=d, seed=s, steps=self.steps, profile=self.profile, **(recipe_fields(r) | self.overrides))
            for r in self.recipes
            for i in self.inputs
            for c in self.costs
            for n in self.noises
            for d in self.deltas
            for s in range(self.first_seed, self.first_seed + self.seeds)
        ]

    def to_dict(self) -> dict[str, Any]:
        return {
            "inputs": [i.value for i in self.inputs],
            "costs": list(self.costs),
            "noises": [n.value for n in self.noises],
            "deltas": list(self.deltas),
            "seeds": self.seeds,
            "steps": self.steps,
            "profile": self.profile.value,
            "overrides": dict(self.overrides),
        } | ({"recipes": list(self.recipes)} if self.recipes != ("paper",) else {}) | ({"first_seed": self.first_seed} if self.first_seed else {})


def _unique(what: str, values: tuple) -> tuple:
    if not values:
        raise ConfigError(f"a sweep needs at least one {what}")
    if len(set(values)) != len(values):
        raise ConfigError(f"a {what} is listed twice: {[getattr(v, 'value', v) for v in values]}")
    return values


def parse_shard(text: str | None) -> tuple[int, int]:
    """``"I/N"`` → (I, N) with 0 ≤ I < N; None → (0, 1), the whole grid."""
    if text is None:
        return 0, 1
    try:
        index, count = (int(part) for part in text.split("/"))
    except ValueError:
        raise ConfigError(f"--shard must be I/N with whole numbers, for example 0/4; got {text!r}") from None
    if count < 1 or not 0 <= index < count:
        raise ConfigError(f"--shard I/N needs 0 <= I < N, got {text!r}")
    if count > MAX_RUNS:
        raise ConfigError(f"--shard I/N needs N <= {MAX_RUNS:,} (the largest grid's runs), got {text!r}")
    return index, count


def shard(configs: list[TrainConfig], index: int, count: int) -> list[TrainConfig]:
    """Shard ``index`` of ``count``: every count-th run from position index. The shards are
    disjoint and together cover the grid exactly, and each gets a mix of configurations."""
    return configs[index::count]


def sweep_id(spec: SweepSpec, index: int, count: int) -> str:
    """A readable id: the run count, the shard, and a hash of the spec."""
    digest = hashlib.sha256(json.dumps(spec.to_dict(), sort_keys=True).encode()).hexdigest()[:8]
    part = f"-shard{index}of{count}" if count > 1 else ""
    return f"sweep-{len(spec.configs())}runs{part}-{digest}"


PAPER = SweepSpec()
"""The paper's 2 × 8 × 2 × 3 × 4 = 384 learning processes (160,000 steps each)."""
