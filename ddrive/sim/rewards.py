"""The rewards of SPEC §2 as pure functions: c_out, c_s, the costs c1…c8 and the δ table.

Every cost has the signature ``c(q_n, q_prev, delta) -> cost`` where ``q_n`` is the state
after the step, ``q_prev`` the state before it (shape (..., 3) each) and ``delta`` the
vicinity factor (a scalar or an array broadcasting against the batch). The reward is
``r_n = −c_i(q_n, q_prev, δ) − c_out(q_n)``. Nothing else in ddrive holds reward logic.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ddrive.errors import ConfigError, choice_error
from ddrive.sim.model import DEFAULT_PARAMS, DiffDriveParams, distance, heading_error, outside_world

OUT_OF_WORLD_COST = 100.0
GOAL_BONUS = 100.0

DELTAS: tuple[float, ...] = (0.8, 1.0, 1.2)
"""The vicinity factors of Table 2."""


@dataclass(frozen=True)
class Vicinity:
    """The goal region Q_s = {d ≤ d_s, α ≤ α_s} for one δ (Table 2)."""

    delta: float
    d_s: float
    """Distance threshold (m): 0.05·δ."""
    alpha_s: float
    """Orientation threshold (rad): 30°·δ."""


VICINITY: dict[float, Vicinity] = {
    0.8: Vicinity(0.8, 0.04, math.radians(24.0)),
    1.0: Vicinity(1.0, 0.05, math.radians(30.0)),
    1.2: Vicinity(1.2, 0.06, math.radians(36.0)),
}


def check_delta(delta: object) -> float:
    """Return δ as a float if it is one of Table 2's values, else raise ConfigError."""
    try:
        value = float(delta)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise choice_error("delta", delta, DELTAS) from None
    for allowed in DELTAS:
        if value == allowed:
            return allowed
    raise choice_error("delta", delta, DELTAS)


def vicinity(delta: float) -> Vicinity:
    """The thresholds (d_s, α_s) of one δ."""
    return VICINITY[check_delta(delta)]


def thresholds(delta: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """d_s and α_s for a scalar δ or an array of δ values from Table 2."""
    delta_arr = np.asarray(delta, dtype=float)
    if delta_arr.ndim == 0:
        v = vicinity(float(delta_arr))
        return np.asarray(v.d_s), np.asarray(v.alpha_s)
    key = (delta_arr.shape, delta_arr.tobytes())
    cached = _THRESHOLDS.get(key)
    if cached is not None:
        return cached
    d_s = np.full(delta_arr.shape, np.nan)
    alpha_s = np.full(delta_arr.shape, np.nan)
    for value, v in VICINITY.items():
        match = delta_arr == value
        d_s[match], alpha_s[match] = v.d_s, v.alpha_s
    if np.isnan(d_s).any():
        bad = delta_arr[np.isnan(d_s)].flat[0]
        raise choice_error("delta", float(bad), DELTAS)
    d_s.setflags(write=False)
    alpha_s.setflags(write=False)
    if len(_THRESHOLDS) >= 256:
        _THRESHOLDS.clear()
    _THRESHOLDS[key] = (d_s, alpha_s)
    return d_s, alpha_s


_THRESHOLDS: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
"""Thresholds of δ arrays already seen (read-only): a population asks for the same ones every step."""


def in_goal(q: np.ndarray, delta: float | np.ndarray) -> np.ndarray:
    """True where q ∈ Q_s: d(q) ≤ d_s and α(q) ≤ α_s."""
    d_s, alpha_s = thresholds(delta)
    return (distance(q) <= d_s) & (heading_error(q) <= alpha_s)


def c_out(q: np.ndarray, params: DiffDriveParams = DEFAULT_PARAMS) -> np.ndarray:
    """100 where q is on or beyond the world boundary, else 0."""
    return np.where(outside_world(q, params), OUT_OF_WORLD_COST, 0.0)


def c_s(q: np.ndarray, delta: float | np.ndarray) -> np.ndarray:
    """−100 inside Q_s (a bonus of +100 reward), else 0."""
    return np.where(in_goal(q, delta), -GOAL_BONUS, 0.0)


def _theta(q: np.ndarray) -> np.ndarray:
    return np.asarray(q, dtype=float)[..., 0]


def _x(q: np.ndarray) -> np.ndarray:
    return np.asarray(q, dtype=float)[..., 1]


def _y(q: np.ndarray) -> np.ndarray:
    return np.asarray(q, dtype=float)[..., 2]


def c1(q_n: np.ndarray, q_prev: np.ndarray, delta: float | np.ndarray) -> np.ndarray:
    """θ² + x² + y² + c_s."""
    return _theta(q_n) ** 2 + _x(q_n) ** 2 + _y(q_n) ** 2 + c_s(q_n, delta)


def c2(q_n: np.ndarray, q_prev: np.ndarray, delta: float | np.ndarray) -> np.ndarray:
    """0.7·d + 0.3·θ² + c_s."""
    return 0.7 * distance(q_n) + 0.3 * _theta(q_n) ** 2 + c_s(q_n, delta)


def c3(q_n: np.ndarray, q_prev: np.ndarray, delta: float | np.ndarray) -> np.ndarray:
    """|θ| + 200·(|x| + |y|) + c_s."""
    return np.abs(_theta(q_n)) + 200.0 * (np.abs(_x(q_n)) + np.abs(_y(q_n))) + c_s(q_n, delta)


def c4(q_n: np.ndarray, q_prev: np.ndarray, delta: float | np.ndarray) -> np.ndarray:
    """x² + y² − 100 if d < d_s, else x² + y²."""
    d_s, _ = thresholds(delta)
    squared = _x(q_n) ** 2 + _y(q_n) ** 2
    return np.where(distance(q_n) < d_s, squared - GOAL_BONUS, squared)


def c5(q_n: np.ndarray, q_prev: np.ndarray, delta: float | np.ndarray) -> np.ndarray:
    """−100 if d_n < d_s, else 100·(d_n − d_{n−1})."""
    d_s, _ = thresholds(delta)
    d_n = distance(q_n)
    return np.where(d_n < d_s, -GOAL_BONUS, 100.0 * (d_n - distance(q_prev)))


def c6(q_n: np.ndarray, q_prev: np.ndarray, delta: float | np.ndarray) -> np.ndarray:
    """−100 if d_n < d_s; +1 if d_n ≥ d_{n−1}; −1 if d_n < d_{n−1}."""
    d_s, _ = thresholds(delta)
    d_n = distance(q_n)
    step = np.where(d_n >= distance(q_prev), 1.0, -1.0)
    return np.where(d_n < d_s, -GOAL_BONUS, step)


def c7(q_n: np.ndarray, q_prev: np.ndarray, delta: float | np.ndarray) -> np.ndarray:
    """γ·d + (1 − γ)·θ² + c_s, with γ = clip(d, 0, 1)."""
    d_n = distance(q_n)
    weight = np.clip(d_n, 0.0, 1.0)
    return weight * d_n + (1.0 - weight) * _theta(q_n) ** 2 + c_s(q_n, delta)


def c8(q_n: np.ndarray, q_prev: np.ndarray, delta: float | np.ndarray) -> np.ndarray:
    """−50 near the goal with α ≥ α_s; −100 near it with α < α_s; else 80·Δd + 20·Δα."""
    d_s, alpha_s = thresholds(delta)
    d_n, alpha_n = distance(q_n), heading_error(q_n)
    progress = 80.0 * (d_n - distance(q_prev)) + 20.0 * (alpha_n - heading_error(q_prev))
    near = np.where(alpha_n < alpha_s, -GOAL_BONUS, -50.0)
    return np.where(d_n < d_s, near, progress)


CostFn = Callable[[np.ndarray, np.ndarray, "float | np.ndarray"], np.ndarray]

COSTS: dict[str, CostFn] = {"c1": c1, "c2": c2, "c3": c3, "c4": c4, "c5": c5, "c6": c6, "c7": c7, "c8": c8}
"""The registry of goal costs, keyed by name."""


def check_cost(name: object) -> str:
    """Return the cost's name if it is in the registry, else raise ConfigError."""
    if isinstance(name, str) and name in COSTS:
        return name
    raise choice_error("cost", name, list(COSTS))


def reward(
    cost: str,
    q_n: np.ndarray,
    q_prev: np.ndarray,
    delta: float | np.ndarray,
    params: DiffDriveParams = DEFAULT_PARAMS,
) -> np.ndarray:
    """r_n = −c_i(q_n, q_{n−1}, δ) − c_out(q_n)."""
    return -COSTS[check_cost(cost)](q_n, q_prev, delta) - c_out(q_n, params)


def _check_threshold_table() -> None:
    for key, v in VICINITY.items():
        if not (math.isclose(v.d_s, 0.05 * key) and math.isclose(v.alpha_s, math.radians(30.0) * key)):
            raise ConfigError(f"vicinity table entry {key} disagrees with d_s = 0.05·δ, α_s = 30°·δ")


_check_threshold_table()
