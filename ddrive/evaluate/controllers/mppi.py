"""``mppi``: model-predictive path integral control, batched over every test of a suite.

G. Williams, N. Wagener, B. Goldfain, P. Drews, J. M. Rehg, B. Boots and E. A. Theodorou,
"Information theoretic MPC for model-based reinforcement learning", ICRA 2017, in the form of
Nav2's MPPI controller (``nav2_mppi_controller``). Every decision, for each test:

1. sample ``samples`` sequences of body commands [ω, v] around the nominal one, u_t + ε_t with
   ε_t ~ N(0, Σ) (Σ diagonal, ``noise_std`` of the robot's ω_max and v_max), clipped to them;
2. roll each through the unicycle kinematics (forward Euler, ``period`` per step) for
   ``horizon`` steps;
3. score it as Nav2's goal critics do, with no path and no obstacles: the mean over the horizon of
   the distance to the goal × ``goal_weight``, plus, once the robot is within ``heading_time`` of
   the goal, the mean heading error × ``heading_weight``, plus a terminal cost on the last
   state's distance and heading (``terminal_weight``: Nav2 stops at a 0.25-m tolerance, a parking
   task at 5 cm, where the running costs alone leave the robot turned but short of the goal), plus
   Williams' control cost γ·Σ_t u_tᵀ Σ⁻¹ ε_t; distances count in seconds at v_max, so that one set
   of weights suits the paper robot (1 m/s, where they are metres) and the Burger (0.22 m/s);
4. average the sampled sequences with the weights exp(−(S_k − min S)/λ) (λ the temperature);
5. apply the first command (held for ``period``), and shift the sequence by one step as the warm
   start of the next decision.

Nav2 plans in [v, ω] within its own velocity limits, and the robot's base controller turns the
command into wheel speeds; so does this controller for Ω: it plans within the preset's ω_max and
v_max and saturates the wheel speeds to their limits, curvature kept (``shared.saturate``).

Nav2's goal checker stops the robot at the goal (``shared.GoalLatch``). The noise of test i
comes from its own generator (PCG64 seeded with [seed, i]), so a test's decisions do not depend on
which other tests share its batch, and the same seed gives the same numbers. Arrays are float32,
as Nav2's are. Nav2's Savitzky–Golay smoothing of the sequence and its path and obstacle critics
are left out: a parking task in free space has neither path nor obstacles.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ddrive.errors import ConfigError
from ddrive.evaluate.controllers.shared import GoalLatch, GoalTolerance, check_positive, saturate
from ddrive.sim.model import DEFAULT_PARAMS, DiffDriveParams, InputType

MAX_SAMPLES = 4096
"""Samples per decision: 1,000 tests × 4,096 samples × the horizon are already gigabytes."""
MAX_HORIZON = 500
MAX_SAMPLE_STEPS = 65_536
"""samples × horizon: half a megabyte of float32 actions per test, half a gigabyte for 1,000 tests."""


REVISION = 1
"""Bumped whenever the commands change for the same options (see ``graceful.REVISION``)."""

@dataclass(frozen=True)
class MppiOptions:
    """MPPI's knobs. Nav2's defaults (2,000 samples of 56 steps at 30 Hz) are for one robot; these
    are sized so that the suites' thousands of tests stay affordable in NumPy."""

    period: float = 0.05
    """The decision period and the model's time step (s): Nav2's ``model_dt`` and 20 Hz."""
    samples: int = 128
    """Sampled sequences per decision (Nav2's ``batch_size``), at most 4,096."""
    horizon: int = 30
    """Steps per sequence (Nav2's ``time_steps``): 1.5 s at the default period; at most 500."""
    temperature: float = 0.3
    """λ, the softmax temperature of the costs (Nav2's ``temperature``)."""
    gamma: float = 0.015
    """γ, the weight of Williams' control cost (Nav2's ``gamma``)."""
    noise_std: float = 0.3
    """The sampling noise's standard deviation as a fraction of each action limit."""
    goal_weight: float = 5.0
    """The weight of the mean distance to the goal (Nav2's GoalCritic ``cost_weight``)."""
    heading_weight: float = 3.0
    """The weight of the mean heading error near the goal (Nav2's GoalAngleCritic ``cost_weight``)."""
    heading_time: float = 0.5
    """Once the robot is this close to the goal, in seconds at v_max, the heading error counts
    (GoalAngleCritic's ``threshold_to_consider``, 0.5 m, at 1 m/s)."""
    terminal_weight: float = 10.0
    """The weight of the last state's distance plus ``terminal_heading`` × its heading error."""
    terminal_heading: float = 0.1
    """Seconds of distance at v_max that the terminal cost counts per radian of heading error."""
    seed: int = 0
    """The seed of the sampling noise."""
    goal: GoalTolerance = field(default_factory=GoalTolerance)
    """Where the goal checker stops the robot."""

    def __post_init__(self) -> None:
        check_positive(self, ("period", "temperature", "noise_std", "heading_time"), ("gamma", "goal_weight", "heading_weight", "terminal_weight", "terminal_heading"))
        for name, low, high in (("temperature", 1e-6, 1e6), ("noise_std", 1e-6, 10.0), ("gamma", 0.0, 1e6), ("goal_weight", 0.0, 1e6), ("heading_weight", 0.0, 1e6),
                                ("terminal_weight", 0.0, 1e6), ("terminal_heading", 0.0, 1e6)):
            if not low <= getattr(self, name) <= high:
                raise ConfigError(f"{name} must be from {low:g} to {high:g} (float32 costs), got {getattr(self, name)!r}")
        if self.samples * self.horizon > MAX_SAMPLE_STEPS:
            raise ConfigError(f"samples × horizon must be at most {MAX_SAMPLE_STEPS:,} (memory per test), got {self.samples * self.horizon:,}")
        for name, most in (("samples", MAX_SAMPLES), ("horizon", MAX_HORIZON)):
            if not 1 <= getattr(self, name) <= most:
                raise ConfigError(f"{name} must be from 1 to {most:,}, got {getattr(self, name)!r}")
        if self.seed < 0:
            raise ConfigError(f"seed must be >= 0, got {self.seed!r}")


def rollout_costs(states: np.ndarray, sequences: np.ndarray, options: MppiOptions, v_max: float) -> np.ndarray:
    """The goal critics' cost of each sampled sequence: states (n, 3), sequences (n, K, H, 2) of
    [ω, v] → (n, K); distances count in seconds at ``v_max``."""
    dt = np.float32(options.period)
    n, k = sequences.shape[:2]
    theta = np.repeat(states[:, 0:1].astype(np.float32), k, axis=1)
    x = np.repeat(states[:, 1:2].astype(np.float32), k, axis=1)
    y = np.repeat(states[:, 2:3].astype(np.float32), k, axis=1)
    distance_sum = np.zeros((n, k), dtype=np.float32)
    heading_sum = np.zeros((n, k), dtype=np.float32)
    for t in range(options.horizon):
        omega, v = sequences[:, :, t, 0], sequences[:, :, t, 1]
        x = x + v * np.cos(theta) * dt
        y = y + v * np.sin(theta) * dt
        theta = theta + omega * dt
        distance = np.sqrt(x * x + y * y) / np.float32(v_max)
        distance_sum += distance
        heading = np.abs(np.mod(theta + np.float32(np.pi), np.float32(2 * np.pi)) - np.float32(np.pi))
        heading_sum += heading
    horizon = np.float32(options.horizon)
    near = (np.hypot(states[:, 1], states[:, 2]) / v_max < options.heading_time).astype(np.float32)[:, None]
    running = options.goal_weight * distance_sum / horizon + options.heading_weight * near * heading_sum / horizon
    return running + options.terminal_weight * (distance + options.terminal_heading * heading)


class MppiController:
    """States (n, 3) → actions (n, 2): one MPPI iteration per call for every test at once; keeps
    each test's nominal sequence and noise generator until ``reset``."""

    def __init__(self, input_type: InputType = InputType.U, params: DiffDriveParams = DEFAULT_PARAMS, options: MppiOptions = MppiOptions()) -> None:
        self.input_type, self.params, self.options = InputType.parse(input_type), params, options
        self.limits = params.action_limits(InputType.U).astype(np.float32)
        self.goal = GoalLatch(options.goal)
        self.reset()

    def reset(self) -> None:
        self.goal.reset()
        self.nominal = np.zeros((0, self.options.horizon, 2), dtype=np.float32)
        self.generators: list[np.random.Generator] = []
        self.last_costs = np.zeros(0, dtype=np.float32)

    def _start(self, n: int) -> None:
        o = self.options
        self.nominal = np.zeros((n, o.horizon, 2), dtype=np.float32)
        self.generators = [np.random.Generator(np.random.PCG64([o.seed, i])) for i in range(n)]

    def noise(self) -> np.ndarray:
        """ε of every test, (n, K, H, 2), in the actions' units."""
        o = self.options
        shape = (o.samples, o.horizon, 2)
        draws = np.stack([g.standard_normal(shape, dtype=np.float32) for g in self.generators])
        return draws * (np.float32(o.noise_std) * self.limits)

    def plan(self, states: np.ndarray) -> np.ndarray:
        """One MPPI iteration: the updated nominal sequences (n, H, 2)."""
        o = self.options
        sigma = np.float32(o.noise_std) * self.limits
        sampled = np.clip(self.nominal[:, None] + self.noise(), -self.limits, self.limits)
        epsilon = sampled - self.nominal[:, None]
        costs = rollout_costs(states, sampled, o, self.params.v_max)
        costs += np.float32(o.gamma) * np.einsum("nhc,nkhc->nk", self.nominal / sigma**2, epsilon)
        weights = np.exp(-(costs - costs.min(axis=1, keepdims=True)) / np.float32(o.temperature))
        weights /= weights.sum(axis=1, keepdims=True)
        self.last_costs = np.einsum("nk,nk->n", weights, costs)
        return np.einsum("nk,nkhc->nhc", weights, sampled)

    def __call__(self, states: np.ndarray) -> np.ndarray:
        states = np.asarray(states, dtype=float)
        if len(self.nominal) != len(states):
            self._start(len(states))
        plan = self.plan(states)
        broken = ~np.isfinite(plan).all(axis=(1, 2))  # a non-finite state: start that test's plan afresh, and stop
        plan[broken] = 0.0
        command = plan[:, 0].astype(float)
        self.nominal = np.concatenate([plan[:, 1:], plan[:, -1:]], axis=1)
        return saturate(np.where(self.goal.update(states)[:, None], 0.0, command), self.input_type, self.params)
