"""The environment demo behind ``ddrive env rollout``: a constant action from one start state."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from ddrive import rng
from ddrive.env import RobotSpec
from ddrive.model import DEFAULT_PARAMS, DiffDriveParams, InputType, Profile, distance, start_states_from_uniforms
from ddrive.rewards import in_goal
from ddrive.rollout import constant_policy, rollout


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
    """Roll out ``action`` for ``steps`` steps from ``start`` (or a start drawn from ``seed``)."""
    spec = RobotSpec(input_type=InputType.parse(input_type), cost=cost, delta=delta, profile=Profile.parse(profile))
    if start is None:
        uniforms = rng.uniforms(rng.stream_keys([seed], "demo-start"), 0, 3)
        start_state = start_states_from_uniforms(uniforms, spec.spawn, params)
    else:
        start_state = np.asarray([start], dtype=float)
    traj = rollout(constant_policy(action), start_state, [spec], steps, params)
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
