"""Closed-loop rollouts of a policy from given start states, without auto-reset.

One rollout function serves the ``ddrive env rollout`` demo, validation tests, the scenario
suites and the reference controllers: each test starts at its own state and runs until it
leaves the world (escaped) or reaches ``max_steps``. It steps a ``ddrive.sim.simulator.Simulator``
(the kinematic one unless another factory is given), the robot perturbed or not.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from ddrive.errors import ConfigError
from ddrive.sim.model import DEFAULT_PARAMS, DiffDriveParams
from ddrive.sim.perturbations import Perturbations, StartDistribution
from ddrive.sim.simulator import RobotSpec, SimulatorFactory, simulator_factory

Policy = Callable[[np.ndarray], np.ndarray]
"""Maps states (n, 3) to actions (n, 2) in each robot's own units."""


@dataclass(frozen=True)
class Trajectories:
    """n tests of up to T steps. Entries after a test's end are NaN."""

    states: np.ndarray
    """(n, T + 1, 3): q_0 … q_N of each test."""
    actions: np.ndarray
    """(n, T, 2): the applied actions u_0 … u_{N−1} in the input type's own units (as the policy
    commanded them, clipped to the limits)."""
    omega_v: np.ndarray
    """(n, T, 2): the [ω, v] the robot moved with: the same actions, unless a latency or a wheel
    mismatch stands between the command and the wheels (``BatchStep.executed``)."""
    rewards: np.ndarray
    """(n, T): r_1 … r_N."""
    lengths: np.ndarray
    """(n,): N, the number of steps each test took."""
    escaped: np.ndarray
    """(n,): the test ended by leaving the world."""


def rollout(
    policy: Policy,
    start_states: np.ndarray,
    specs: Sequence[RobotSpec],
    max_steps: int,
    params: DiffDriveParams = DEFAULT_PARAMS,
    perturbations: Perturbations | None = None,
    simulator: SimulatorFactory | None = None,
) -> Trajectories:
    """Run ``policy`` from each start state (n, 3) under its spec for at most ``max_steps`` steps,
    on the robot ``params`` with ``perturbations`` (its latency and mismatch; the tests start
    where they are given; observation noise is the policy's to see), simulated by ``simulator``."""
    start_states = np.asarray(start_states, dtype=float)
    n = len(start_states)
    if not 1 <= max_steps <= params.max_episode_steps:
        raise ConfigError(f"steps must be between 1 and {params.max_episode_steps}, got {max_steps}")
    robot = None if perturbations is None or not perturbations.steps_differ else [replace(perturbations, starts=StartDistribution())] * n
    env = (simulator or simulator_factory())(specs, [0] * n, params, robot)
    state = env.reset(start_states)
    reset = getattr(policy, "reset", None)
    if reset is not None:  # a policy with memory (the last actions) starts every test afresh
        reset()
    states = np.full((n, max_steps + 1, 3), np.nan)
    actions = np.full((n, max_steps, 2), np.nan)
    omega_v = np.full((n, max_steps, 2), np.nan)
    rewards = np.full((n, max_steps), np.nan)
    lengths = np.full(n, max_steps, dtype=np.int64)
    escaped = np.zeros(n, dtype=bool)
    running = np.ones(n, dtype=bool)
    states[:, 0] = state
    for k in range(max_steps):
        out = env.step(policy(state))
        live = running
        states[live, k + 1] = out.final_state[live]
        actions[live, k] = out.applied_action[live]
        omega_v[live, k] = out.executed[live]
        rewards[live, k] = out.reward[live]
        ended = live & (out.terminated | out.truncated)
        lengths[ended] = k + 1
        escaped |= live & out.terminated
        running = live & ~ended
        if not running.any():
            break
        state = out.state
    return Trajectories(states, actions, omega_v, rewards, lengths, escaped)


def held_policy(policy: Policy, repeat: int) -> Policy:
    """``policy`` evaluated every ``repeat`` calls and its actions held in between: a control
    period of repeat·ΔT, as a run trained with ``action_repeat`` acts."""
    return policy if repeat == 1 else HeldPolicy(policy, repeat)


class HeldPolicy:
    """``held_policy``'s policy; ``reset()`` (a rollout's start) restarts its period and resets the policy it holds."""

    def __init__(self, policy: Policy, repeat: int) -> None:
        self.policy, self.repeat = policy, repeat
        self.calls, self.held = 0, np.zeros((0, 2))

    def reset(self) -> None:
        self.calls = 0
        reset = getattr(self.policy, "reset", None)
        if reset is not None:
            reset()

    def __call__(self, states: np.ndarray) -> np.ndarray:
        if self.calls % self.repeat == 0:
            self.held = self.policy(states)
        self.calls += 1
        return self.held


def constant_policy(action: Sequence[float]) -> Policy:
    """A policy that applies the same action from every state."""
    fixed = np.asarray(action, dtype=float)
    if fixed.shape != (2,):
        raise ConfigError(f"a constant action needs 2 values, got {list(np.ravel(fixed))}")
    return lambda states: np.broadcast_to(fixed, (len(states), 2))
