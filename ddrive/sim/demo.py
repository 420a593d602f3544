"""The environment demo behind ``ddrive env rollout``: a constant action from one start state."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ddrive import rng
from ddrive.errors import ConfigError
from ddrive.sim.model import DEFAULT_PARAMS, DiffDriveParams, distance, start_states_from_uniforms, wrap_heading
from ddrive.sim.rewards import in_goal
from ddrive.sim.robot_options import RobotOptions
from ddrive.sim.rollout import constant_policy, rollout

ACTION_MAX = 1e6
"""The largest |action component| a rollout takes, in the input type's units (rad/s, m/s): the
paper profile leaves actions unbounded, and within this bound one step moves the robot at most
5 km (ΔT · 1e6 m/s), so every cost of a step, squares included, stays a finite number. The
bounded profile clips actions to the robot's limits, far below it."""
SEED_MAX = 2**63 - 1
"""The largest seed of a drawn start, as a run's (``ddrive.learn.config.SEED_MAX``)."""


@dataclass(frozen=True)
class RolloutReport:
    """A constant-action rollout as rows: row k holds q_k, the action u_{k−1} as [ω, v] and r_k."""

    input_type: str
    cost: str
    delta: float
    profile: str
    action: list[float]
    start: list[float]
    steps: int
    escaped: bool
    total_reward: float
    rows: list[dict[str, Any]]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def constant_action_rollout(
    action: Sequence[float],
    input_type: str = "U",
    cost: str = "c8",
    delta: float = 0.8,
    profile: str = "bounded",
    steps: int = 100,
    start: Sequence[float] | None = None,
    seed: int = 0,
    params: DiffDriveParams = DEFAULT_PARAMS,
) -> RolloutReport:
    """Roll out ``action`` for ``steps`` steps from ``start`` (or a start drawn from ``seed``).

    Each action component is a finite number of magnitude at most ``ACTION_MAX``; the start's x
    and y lie in the world (on its wall at most) and its θ may be any finite number, wrapped to
    [−π, π); ``seed`` is from 0 to 2**63 − 1. Anything else is a ConfigError, before any step.
    """
    robot = RobotOptions.parse(params, input_type=input_type, cost=cost, delta=delta, profile=profile)
    spec = robot.spec
    check_action(action)
    if start is None:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed <= SEED_MAX:
            raise ConfigError(f"seed must be an integer from 0 to {SEED_MAX} (2**63−1), got {seed!r}")
        uniforms = rng.uniforms(rng.stream_keys([seed], "demo-start"), 0, 3)
        start_state = start_states_from_uniforms(uniforms, spec.spawn, robot.params)
    else:
        start_state = wrap_heading(check_start(start, robot.params)[None, :])
    traj = rollout(constant_policy(action), start_state, [spec], steps, robot.params)
    n = int(traj.lengths[0])
    states = traj.states[0, : n + 1]
    d = distance(states)
    goal = in_goal(states, spec.delta)
    rows = []
    for k in range(n + 1):
        acted = k > 0
        rows.append(
            {
                "k": k,
                "theta": float(states[k, 0]),
                "x": float(states[k, 1]),
                "y": float(states[k, 2]),
                "omega": float(traj.omega_v[0, k - 1, 0]) if acted else None,
                "v": float(traj.omega_v[0, k - 1, 1]) if acted else None,
                "reward": float(traj.rewards[0, k - 1]) if acted else None,
                "d": float(d[k]),
                "in_goal": bool(goal[k]),
            }
        )
    return RolloutReport(
        input_type=spec.input_type.value,
        cost=spec.cost,
        delta=spec.delta,
        profile=spec.profile.value,
        action=[float(a) for a in action],
        start=[float(s) for s in start_state[0]],
        steps=n,
        escaped=bool(traj.escaped[0]),
        total_reward=float(np.sum(traj.rewards[0, :n])),
        rows=rows,
    )


def check_action(action: Sequence[float]) -> np.ndarray:
    """The action as 2 floats, each finite and at most ``ACTION_MAX`` in magnitude, or a ConfigError."""
    values = np.asarray(action, dtype=float)
    if values.shape != (2,) or not np.isfinite(values).all():
        raise ConfigError(f"action must be 2 finite numbers, got {list(np.ravel(values))!r}")
    if np.abs(values).max() > ACTION_MAX:
        raise ConfigError(f"action components must each be at most {ACTION_MAX:g} in magnitude (so that every reward is finite), got {values.tolist()!r}")
    return values


def check_start(start: Sequence[float], params: DiffDriveParams = DEFAULT_PARAMS) -> np.ndarray:
    """A start [θ, x, y] of finite numbers with |x| ≤ x_max and |y| ≤ y_max (the world), or a ConfigError."""
    values = np.asarray(start, dtype=float)
    if values.shape != (3,) or not np.isfinite(values).all():
        raise ConfigError(f"start must be 3 finite numbers [θ, x, y], got {list(np.ravel(values))!r}")
    if abs(values[1]) > params.x_max or abs(values[2]) > params.y_max:
        raise ConfigError(f"start x and y must lie in the world, |x| <= {params.x_max:g} m and |y| <= {params.y_max:g} m, got {values[1]:g}, {values[2]:g}")
    return values
