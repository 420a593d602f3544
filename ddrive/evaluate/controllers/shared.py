"""What the reference controllers share: commands within the robot's limits, and a goal checker.

A controller computes a body command [ω, v]; the robot takes it in its input type's units, within
its action limits (``DiffDriveParams.action_limits``). ``saturate`` scales the whole command down
until every component is within its limit, so the curvature ω/v, the path the robot follows, is
kept while the speed drops (what Nav2's controllers do when they bound ω and then follow the
curvature with v). ``GoalLatch`` is the goal checker that stops Nav2's controllers at the goal.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, is_dataclass, replace
from typing import Any, TypeVar, get_type_hints

import numpy as np

from ddrive.errors import ConfigError, choice_error
from ddrive.sim.model import DiffDriveParams, InputType, body_to_wheels, wrap_angle

T = TypeVar("T")


def within_limits(actions: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """``actions`` (n, 2) scaled down, each row as a whole, until |a_i| ≤ limit_i."""
    scale = np.max(np.abs(actions) / limits, axis=1, keepdims=True)
    return actions / np.maximum(scale, 1.0)


def saturate(command: np.ndarray, input_type: InputType, params: DiffDriveParams) -> np.ndarray:
    """Body commands [ω, v] (n, 2) as actions of ``input_type`` within the robot's limits, curvature kept."""
    if input_type is InputType.U:
        return within_limits(command, params.action_limits(InputType.U))
    return within_limits(body_to_wheels(command, params), params.action_limits(InputType.OMEGA))


@dataclass(frozen=True)
class GoalTolerance:
    """Nav2's goal checker (``nav2_controller::SimpleGoalChecker``, stateful): once a robot is within
    ``xy`` metres of the goal and ``yaw`` radians of its heading, its goal is reached and the
    controller server sends zero velocity from then on. ddrive's defaults sit inside the goal
    region of every δ (d_s ≥ 0.04 m, α_s ≥ 24°); Nav2's own (0.25 m, 0.25 rad) suit a larger robot."""

    xy: float = 0.025
    """The distance within which the position counts as reached (m)."""
    yaw: float = 0.25
    """The heading error within which the heading counts as reached (rad)."""

    def __post_init__(self) -> None:
        check_positive(self, (), ("xy", "yaw"))


class GoalLatch:
    """Which tests have reached their goal (``GoalTolerance``), latched until ``reset``."""

    def __init__(self, tolerance: GoalTolerance) -> None:
        self.tolerance = tolerance
        self.reached = np.zeros(0, dtype=bool)

    def reset(self) -> None:
        self.reached = np.zeros(0, dtype=bool)

    def update(self, states: np.ndarray) -> np.ndarray:
        """The latch after seeing ``states`` (n, 3): (n,) bool."""
        if len(self.reached) != len(states):
            self.reached = np.zeros(len(states), dtype=bool)
        near = np.hypot(states[:, 1], states[:, 2]) <= self.tolerance.xy
        self.reached |= near & (np.abs(wrap_angle(states[:, 0])) <= self.tolerance.yaw)
        return self.reached


def parse_value(text: str, kind: type, key: str) -> Any:
    """One option's text as its field's type (float, int or bool), or ConfigError naming ``key``."""
    text = text.strip()
    if kind is bool:
        if text.lower() in ("true", "1", "yes", "on"):
            return True
        if text.lower() in ("false", "0", "no", "off"):
            return False
        raise ConfigError(f"controller option {key} must be true or false, got {text!r}")
    try:
        value = kind(text)
    except ValueError:
        raise ConfigError(f"controller option {key} must be {'a whole number' if kind is int else 'a number'}, got {text!r}") from None
    if kind is float and not math.isfinite(value):
        raise ConfigError(f"controller option {key} must be finite, got {text!r}")
    return value


def with_options(defaults: T, settings: Mapping[str, str], prefix: str = "") -> T:
    """``defaults`` (a frozen options dataclass) with ``settings`` (``key`` or ``group.key`` → text)
    applied; an unknown key is a ConfigError that lists the known ones."""
    hints = get_type_hints(type(defaults))
    known = {f.name: f for f in fields(defaults)}  # type: ignore[arg-type]
    changes: dict[str, Any] = {}
    groups: dict[str, dict[str, str]] = {}
    for key, text in settings.items():
        head, _, rest = key.partition(".")
        if head not in known:
            raise choice_error("controller option", prefix + key, [prefix + name for name in known])
        if is_dataclass(hints[head]):
            if not rest:
                raise ConfigError(f"controller option {prefix + head} is a group: give {prefix + head}.<key>")
            groups.setdefault(head, {})[rest] = text
        elif rest:
            raise choice_error("controller option", prefix + key, [prefix + name for name in known])
        else:
            kind = hints[head]
            changes[head] = parse_value(text, kind, prefix + key)
    for head, group in groups.items():
        changes[head] = with_options(getattr(defaults, head), group, f"{prefix}{head}.")
    try:
        return replace(defaults, **changes)  # type: ignore[type-var]
    except ConfigError as error:
        raise ConfigError(f"controller options: {error}") from None


def check_positive(options: object, names: tuple[str, ...], allow_zero: tuple[str, ...] = ()) -> None:
    """ConfigError unless each named field of ``options`` is a finite number > 0 (≥ 0 for ``allow_zero``)."""
    for name in names + allow_zero:
        value = getattr(options, name)
        if not (math.isfinite(value) and (value >= 0 if name in allow_zero else value > 0)):
            raise ConfigError(f"{name} must be a finite number {'>= 0' if name in allow_zero else '> 0'}, got {value!r}")


def decision_steps(period: float | None, params: DiffDriveParams, name: str = "period") -> int:
    """A decision period (s; None: every step) as whole steps of ΔT, or ConfigError naming ``name``."""
    if period is None:
        return 1
    steps = round(period / params.dt)
    if steps < 1 or abs(steps * params.dt - period) > 1e-9 * max(1.0, period):
        raise ConfigError(f"{name} must be a whole number of the robot's {params.dt * 1000:g} ms steps, got {period!r} s")
    return steps
