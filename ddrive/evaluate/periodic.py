"""Evaluation during training (``TrainConfig.eval_every``), as SB3's ``EvalCallback`` does it.

Every ``eval_every`` training steps, and at the last one, each member's actor is rolled out
noise-free, at its control period, on the nominal robot, from a fixed set of ``eval_tests`` start
states. They come from their own seed (``PERIODIC_SEED``), never the validation's 10 start states
(``EVAL_SEED``) nor a suite's (``SUITE_SEED``): the best actor is chosen on starts that the
reported figures do not use. The evaluation reads the actor's weights and draws nothing, so a run
trains exactly as it would without it. An evaluation's score is its success rate; between equal
rates, the lower mean J_xy is better.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import astuple, dataclass, fields
from typing import TYPE_CHECKING

import numpy as np

from ddrive import rng
from ddrive.evaluate.indicators import validate_starts
from ddrive.sim.model import DiffDriveParams, Spawn, start_states_from_uniforms
from ddrive.sim.rollout import held_policy

if TYPE_CHECKING:
    from ddrive.learn.config import TrainConfig

PERIODIC_SEED = 20261221
"""The seed of the evaluation set: neither the validation's nor a suite's."""
PERIODIC_STREAM = "periodic-eval-start"
MAX_BATCH_TESTS = 32_000
"""Tests of one batched rollout (members × tests), as the suites bound theirs: about 3 GB of trajectories."""


def periodic_start_states(n_tests: int, spawn: Spawn, params: DiffDriveParams) -> np.ndarray:
    """The evaluation set (n, 3): test i's start is the same in every run and at every evaluation."""
    keys = np.repeat(rng.stream_keys([PERIODIC_SEED], PERIODIC_STREAM), n_tests)
    return start_states_from_uniforms(rng.uniforms(keys, np.arange(n_tests), 3), spawn, params)


@dataclass(frozen=True)
class EvalPoint:
    """One evaluation of one actor: its step and what its tests gave."""

    step: int
    success_rate: float
    escape_rate: float
    mean_J_xy: float
    mean_J_qk: float
    mean_return: float
    """The mean of each test's summed reward under the run's own cost."""

    def better_than(self, other: EvalPoint | None) -> bool:
        """A higher success rate, or the same one with a lower mean J_xy (ties keep the earlier)."""
        if other is None:
            return True
        if self.success_rate != other.success_rate:
            return self.success_rate > other.success_rate
        return self.mean_J_xy < other.mean_J_xy

    def to_row(self) -> list[float]:
        return [float(v) for v in astuple(self)]

    @classmethod
    def from_row(cls, row: Sequence[float]) -> EvalPoint:
        return cls(int(row[0]), *(float(v) for v in row[1:]))

    def to_dict(self) -> dict[str, float | int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


COLUMNS = tuple(f.name for f in fields(EvalPoint))


def best_of(points: Sequence[EvalPoint]) -> int | None:
    """The index of the best evaluation (the earliest of equals), or None if there is none."""
    best: int | None = None
    for i, point in enumerate(points):
        if point.better_than(None if best is None else points[best]):
            best = i
    return best


def evaluate_actors(configs: Sequence[TrainConfig], arrays: Sequence[dict[str, np.ndarray]], step: int) -> list[EvalPoint]:
    """Evaluate actors that share a network, robot and control period (one population) in one
    batched rollout, each on its config's evaluation set."""
    from ddrive.learn.policy import ActorPolicy

    first = configs[0]
    per_batch = max(1, MAX_BATCH_TESTS // first.eval_tests)
    if len({c.eval_tests for c in configs}) == 1 and len(configs) > per_batch:  # at most MAX_BATCH_TESTS tests in memory at once
        return [p for i in range(0, len(configs), per_batch) for p in evaluate_actors(configs[i : i + per_batch], arrays[i : i + per_batch], step)]
    if len({c.eval_tests for c in configs}) > 1:  # one batch of equal-sized blocks: evaluate each size alone
        points: dict[int, EvalPoint] = {}
        for n in dict.fromkeys(c.eval_tests for c in configs):
            members = [i for i, c in enumerate(configs) if c.eval_tests == n]
            for i, point in zip(members, evaluate_actors([configs[i] for i in members], [arrays[i] for i in members], step), strict=True):
                points[i] = point
        return [points[i] for i in range(len(configs))]
    starts = np.concatenate([periodic_start_states(c.eval_tests, c.spawn, c.robot) for c in configs])
    policy = held_policy(ActorPolicy(list(configs), list(arrays)), first.action_repeat)
    validations = validate_starts(policy, [c.robot_spec for c in configs], starts, first.robot)
    out = []
    for v in validations:
        returns = np.nansum(v.trajectories.rewards, axis=1)
        out.append(EvalPoint(step, float(v.success.mean()), float(v.escaped.mean()), float(v.indicators["J_xy"].mean()), float(v.indicators["J_qk"].mean()), float(returns.mean())))
    return out
