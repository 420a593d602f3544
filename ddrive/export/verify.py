"""What an exported model must prove before it is written.

1. **Per-state parity.** On every checked state the model's action is within ``allowed_error``
   of the exact actor (its float32 weights in float64): the floor ``PARITY_TOLERANCE``, or the
   proven float32 rounding bound of that state where it is larger. Not a fixed distance to the
   torch actor, which is a float32 evaluation too and rounds differently from CPU to CPU. The
   states: a grid inside and beyond the world, the same states with headings turned by whole
   turns (the model wraps θ itself), every state the run's validation visited, and every state
   the model's own closed loop visited.
2. **Closed-loop agreement.** The model drives the run's validation tests, holding its actions
   for the run's control period as ``ddrive eval`` does; the report gives the largest position
   and heading gap to the torch actor's trajectories over time and each test's outcome.

A policy that keeps correcting near the goal amplifies a float32 rounding of its action into
a different trajectory, so trajectories of two correct models need not agree to the last
digit. The export therefore refuses a model only for what would mislead its user: a parity
error above the allowance on any checked state. Because parity is also checked on every
state of the model's own closed loop, its trajectory is one the exact actor would drive
with its actions moved by at most the allowance, as the torch actor's is; an outcome that
differs then comes from the amplification, and is reported as such. How large that
amplification is, is measured every time: the torch actor against itself with every action
moved by one float32 ulp (``torch_one_ulp``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ddrive.evaluate.indicators import DEFAULT_TESTS, Validation, validate_many
from ddrive.export.actor import (
    PARITY_TOLERANCE,
    DeployableActor,
    allowance_used,
    allowed_error,
    parity_error,
    parity_states,
    reference_float64,
    unwrapped_heading_states,
    wrap_heading,
)
from ddrive.sim.model import wrap_angle
from ddrive.sim.rollout import held_policy

Policy = Callable[[np.ndarray], np.ndarray]
"""float32-castable model inputs (n, 3), or (n, 3 + 2·last_actions) → actions (n, 2)."""

STATE_SETS = ("grid", "headings", "validation", "own_closed_loop")
"""The states every format is checked on (see the module docstring)."""


def outcome(validation: Validation) -> list[str]:
    """Each test's outcome: parked (final state in Q_s), escaped (left the world) or neither."""
    return ["parked" if s else ("escaped" if e else "neither") for s, e in zip(validation.success, validation.escaped, strict=True)]


def visited_states(validation: Validation) -> np.ndarray:
    """Every state of every test, float32 (n_states, 3)."""
    states = validation.trajectories.states.reshape(-1, 3)
    return states[~np.isnan(states[:, 0])].astype(np.float32)


def trajectory_agreement(expected: Validation, got: Validation) -> dict[str, Any]:
    """How far ``got``'s trajectories stray from ``expected``'s, step by step, and their outcomes."""
    a, b = expected.trajectories.states, got.trajectories.states
    both = ~np.isnan(a[..., 0]) & ~np.isnan(b[..., 0])
    position = np.where(both, np.hypot(a[..., 1] - b[..., 1], a[..., 2] - b[..., 2]), 0.0)
    heading = np.where(both, np.abs(wrap_angle(np.nan_to_num(a[..., 0] - b[..., 0]))), 0.0)
    differs = (position > 0) | (heading > 0) | (both != (~np.isnan(a[..., 0]) | ~np.isnan(b[..., 0])))
    wanted, seen = outcome(expected), outcome(got)
    per_test: list[dict[str, Any]] = []
    for i in range(len(wanted)):
        steps = np.flatnonzero(differs[i])
        per_test.append({
            "test": i, "expected": wanted[i], "got": seen[i],
            "max_position_gap_m": float(position[i].max()), "max_heading_gap_rad": float(heading[i].max()),
            "first_difference_step": int(steps[0]) if len(steps) else None,
        })
    firsts = [t["first_difference_step"] for t in per_test if t["first_difference_step"] is not None]
    return {
        "tests": len(wanted),
        "identical_tests": sum(t["first_difference_step"] is None for t in per_test),
        "max_position_gap_m": float(position.max()),
        "max_heading_gap_rad": float(heading.max()),
        "first_difference_step": min(firsts) if firsts else None,
        "same_outcome_tests": sum(w == s for w, s in zip(wanted, seen, strict=True)),
        "outcome_differences": [{"test": t["test"], "expected": t["expected"], "got": t["got"]} for t in per_test if t["expected"] != t["got"]],
        "per_test": per_test,
    }


class _Recorded:
    """A policy that keeps every state it was asked about and every action it gave."""

    def __init__(self, policy: Policy) -> None:
        self.policy = policy
        self.states: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []

    def __call__(self, states: np.ndarray) -> np.ndarray:
        actions = self.policy(states)
        self.states.append(np.asarray(states, dtype=np.float32))
        self.actions.append(np.asarray(actions, dtype=np.float64))
        return actions

    def calls(self) -> tuple[np.ndarray, np.ndarray]:
        return np.concatenate(self.states), np.concatenate(self.actions)


class WithLastActions:
    """A model that also takes its last actions, driven as a deployment drives it: called with
    states (n, 3), it adds the actions it returned at its last calls (zeros after ``reset``)."""

    def __init__(self, policy: Policy, last_actions: int) -> None:
        self.policy, self.last_actions = policy, last_actions
        self.memory: np.ndarray | None = None

    def reset(self) -> None:
        self.memory = None

    def __call__(self, states: np.ndarray) -> np.ndarray:
        if self.memory is None or len(self.memory) != len(states):
            self.memory = np.zeros((len(states), 2 * self.last_actions))
        actions = np.asarray(self.policy(np.column_stack([states, self.memory])), dtype=np.float64)
        self.memory = np.column_stack([actions, self.memory[:, :-2]])
        return actions


def one_ulp_up(policy: Policy) -> Policy:
    """``policy`` with every action moved by one float32 ulp towards +∞: the smallest change a
    float32 model can make, to measure how much the closed loop amplifies it."""
    return lambda states: np.nextafter(policy(states).astype(np.float32), np.float32(np.inf)).astype(np.float64)


@dataclass
class FormatCheck:
    """The checks of one format."""

    name: str
    parity: dict[str, dict[str, float | int]]
    """Per state set: ``states``; ``max_error`` and ``max_error_vs_torch``, |exported − reference|
    relative above magnitude 1, against the exact (float64) actor and the torch actor; and
    ``allowance_used``, max |exported − exact| / allowed_error (at most 1 passes)."""
    closed_loop: dict[str, Any]

    @property
    def worst(self) -> tuple[str, float]:
        """The state set that used most of its allowance, and its largest error against the torch actor."""
        name = max(self.parity, key=lambda k: self.parity[k]["allowance_used"])
        return name, float(self.parity[name]["max_error_vs_torch"])

    @property
    def passed(self) -> bool:
        return all(float(p["allowance_used"]) <= 1.0 for p in self.parity.values())

    def to_dict(self) -> dict[str, Any]:
        return {"passed": self.passed, "parity_tolerance": PARITY_TOLERANCE, "parity": self.parity, "closed_loop": self.closed_loop}


class Verifier:
    """The references a run's exports are checked against, computed once for all formats."""

    def __init__(self, actor: DeployableActor, torch_policy: Policy, n_tests: int = DEFAULT_TESTS) -> None:
        self.actor = actor
        self.torch_policy = lambda states: torch_policy(wrap_heading(states))
        self.n_tests = n_tests
        recorded = _Recorded(self.torch_policy)
        self.validation = self._closed_loop(recorded)
        visited = visited_states(self.validation) if not actor.last_actions else recorded.calls()[0]  # with last actions: every input it was given
        grid = parity_states(actor=actor)
        self.states = {"grid": grid, "headings": unwrapped_heading_states(grid), "validation": visited}
        self._references = {name: self.references(states) for name, states in self.states.items()}
        self.torch_one_ulp = trajectory_agreement(self.validation, self._closed_loop(one_ulp_up(self.torch_policy)))
        self.torch_parity = {name: self._parity(ref[1], ref) for name, ref in self._references.items()}
        """The torch actor held to the same allowance: it must pass, as every float32 evaluation does."""

    def _closed_loop(self, policy: Policy) -> Validation:
        config = self.actor.config
        driven = WithLastActions(policy, self.actor.last_actions) if self.actor.last_actions else policy
        return validate_many(held_policy(driven, config.action_repeat), [config.robot_spec], self.n_tests, config.robot)[0]

    def references(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(exact actions in float64, the torch actor's, the allowed error) on ``states``."""
        exact = reference_float64(self.actor, states)
        return exact, self.torch_policy(states), allowed_error(self.actor, states, exact)

    @staticmethod
    def _parity(actions: np.ndarray, references: tuple[np.ndarray, np.ndarray, np.ndarray]) -> dict[str, float | int]:
        exact, torch_actions, allowed = references
        return {
            "states": len(exact),
            "max_error": parity_error(actions, exact),
            "max_error_vs_torch": parity_error(actions, torch_actions),
            "allowance_used": allowance_used(actions, exact, allowed),
        }

    def check(self, name: str, policy: Policy) -> FormatCheck:
        """Parity on every state set and the closed loop of one format's model."""
        parity = {set_name: self._parity(policy(states), self._references[set_name]) for set_name, states in self.states.items()}
        recorded = _Recorded(policy)
        loop = self._closed_loop(recorded)
        asked, acted = recorded.calls()  # exactly the actions that drove the loop, in the batches it used
        parity["own_closed_loop"] = self._parity(acted, self.references(asked))
        agreement = trajectory_agreement(self.validation, loop)
        differences = agreement["outcome_differences"]
        agreement["outcome_differences_cause"] = None if not differences else ("amplification" if parity["own_closed_loop"]["allowance_used"] <= 1 else "model")
        return FormatCheck(name, parity, agreement)

    def summary(self) -> dict[str, Any]:
        """What the checks of every format share: the tolerance, the tests, the torch actor's own
        parity and the amplification baseline."""
        return {
            "parity_tolerance": PARITY_TOLERANCE,
            "tests": self.n_tests,
            "control_period_s": self.actor.control_period,
            "torch_validation": outcome(self.validation),
            "torch_parity": self.torch_parity,
            "torch_one_ulp": self.torch_one_ulp,
        }

    def matches_means(self, means: dict[str, float] | None) -> bool | None:
        """Whether this validation reproduces the stored one's means exactly (None: nothing stored)."""
        if not means:
            return None
        own = self.validation.means()
        return all(own.get(k) == v for k, v in means.items() if k.startswith("mean_") or k in ("success_rate", "escape_rate"))
