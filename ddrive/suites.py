"""Scenario suites: validation beyond the paper's 10 start states and its ideal robot.

A suite is a list of scenarios; a scenario says where the tests start and how the robot and
its sensing differ from the ideal one the policy was trained on (docs/evaluation.md):

- starts on circles of other radii, over the unit disc, or on a grid over the world;
- model mismatch: the robot's true wheel radius or half-track differs from the nominal one
  the policy's commands assume. A U command (ω, v) goes to the wheels through the nominal J
  and is executed through the true one; Ω wheel speeds are executed through the true J;
- observation noise: every observation the policy sees carries Gaussian noise (the state
  itself stays exact);
- latency: the action applied at time t was computed from the observation at t − latency,
  and the robot stands still until the first action arrives.

Policies act at their own control period (held actions), as in validation; success and escape
mean what they mean there. Start states come from the suite's own seed, and every test index
gets the same start and the same noise sequence whichever policy drives it (common random
numbers), so policies are compared on equal terms. Pure NumPy over a policy callable: the
store side is ``ddrive.runs.suites``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from ddrive import rng
from ddrive.env import RobotSpec
from ddrive.errors import choice_error
from ddrive.evaluate import TestResults, Validation, summary, validate_starts
from ddrive.model import DEFAULT_PARAMS, DiffDriveParams, InputType, Profile, body_to_wheels, wheels_to_body
from ddrive.rollout import Policy

SUITE_SEED = 20261216
"""The seed of every suite's start states and noise: never the validation's (``EVAL_SEED``)."""
DEFAULT_SUITE_TESTS = 1000
REGION_SPACING = 0.25
"""Start positions of the region suite: a grid of this spacing (m) ..."""
REGION_MARGIN = 0.25
"""... at least this far from the world's walls (m) ..."""
REGION_HEADINGS = 8
"""... with this many headings at each position."""


@dataclass(frozen=True)
class Scenario:
    """Where tests start and what differs from the ideal robot."""

    name: str
    starts: str = "circle"
    """circle (uniform heading and bearing at ``radius``), disk (uniform over the unit disc) or grid."""
    radius: float = 1.0
    wheel_radius_scale: float = 1.0
    """The true wheel radius is this times the nominal one the policy assumes."""
    half_track_scale: float = 1.0
    obs_noise_xy: float = 0.0
    """σ of the noise on the observed x and y (m)."""
    obs_noise_theta: float = 0.0
    """σ of the noise on the observed θ (rad)."""
    latency: float = 0.0
    """Seconds from an observation to the wheels acting on the action computed from it."""

    def parameters(self) -> dict[str, Any]:
        return {k: v for k, v in asdict(self).items() if k != "name"}

    @property
    def start_stream(self) -> str:
        """Scenarios that start alike share their start states (a perturbation against nominal)."""
        return {"circle": f"suite-circle-r{self.radius:g}", "disk": "suite-disk", "grid": "suite-grid"}[self.starts]

    def start_states(self, n_tests: int) -> np.ndarray:
        if self.starts == "grid":
            return region_grid()
        keys = np.repeat(rng.stream_keys([SUITE_SEED], self.start_stream), n_tests)
        u = rng.uniforms(keys, np.arange(n_tests), 3)
        theta, bearing = -math.pi + 2 * math.pi * u[:, 0], 2 * math.pi * u[:, 1]
        radius = np.full(n_tests, self.radius) if self.starts == "circle" else self.radius * np.sqrt(u[:, 2])
        return np.column_stack([theta, radius * np.cos(bearing), radius * np.sin(bearing)])


ROBUSTNESS = (
    Scenario("nominal"),
    Scenario("radius-0.5", radius=0.5),
    Scenario("radius-1.5", radius=1.5),
    Scenario("radius-2.0", radius=2.0),
    Scenario("disk", starts="disk"),
    Scenario("wheel-radius+5%", wheel_radius_scale=1.05),
    Scenario("half-track+5%", half_track_scale=1.05),
    Scenario("obs-noise-1cm-1deg", obs_noise_xy=0.01, obs_noise_theta=math.radians(1.0)),
    Scenario("latency-10ms", latency=0.010),
    Scenario("latency-50ms", latency=0.050),
    Scenario("latency-100ms", latency=0.100),
)
SUITES: dict[str, tuple[Scenario, ...]] = {"robustness": ROBUSTNESS, "region": (Scenario("region", starts="grid"),)}


def region_grid() -> np.ndarray:
    """Every grid position of the world, REGION_MARGIN from its walls, × REGION_HEADINGS headings."""
    edge = DEFAULT_PARAMS.x_max - REGION_MARGIN
    axis = np.arange(-edge, edge + 1e-9, REGION_SPACING)
    headings = -math.pi + 2 * math.pi * np.arange(REGION_HEADINGS) / REGION_HEADINGS
    x, y, theta = np.meshgrid(axis, axis, headings, indexing="ij")
    return np.column_stack([theta.ravel(), x.ravel(), y.ravel()])


def scenarios(suite: str, names: Sequence[str] | None = None) -> tuple[Scenario, ...]:
    """The suite's scenarios, or the named ones of it; an unknown name is a ConfigError naming the choices."""
    if suite not in SUITES:
        raise choice_error("suite", suite, list(SUITES))
    chosen = SUITES[suite]
    if not names:
        return chosen
    by_name = {s.name: s for s in chosen}
    for name in names:
        if name not in by_name:
            raise choice_error(f"scenario of suite {suite}", name, list(by_name))
    return tuple(by_name[name] for name in dict.fromkeys(names))


# --- the perturbed closed loop ----------------------------------------------------------------


def plant(scenario: Scenario, params: DiffDriveParams) -> DiffDriveParams:
    """The robot the environment simulates: the true wheels, and the nominal limits (a U command
    is converted before the environment sees it, so its limits are widened to what the true
    wheels can reach and never clip twice)."""
    if scenario.wheel_radius_scale == 1.0 and scenario.half_track_scale == 1.0:
        return params
    r, b = params.wheel_radius * scenario.wheel_radius_scale, params.half_track * scenario.half_track_scale
    wheel_limit = params.action_limits(InputType.OMEGA)[0]
    reach = max(1.0, scenario.wheel_radius_scale, scenario.wheel_radius_scale / scenario.half_track_scale)
    return replace(params, wheel_radius=r, half_track=b, wheel_speed_max=float(wheel_limit), v_max=params.v_max * reach, omega_max=params.omega_max * reach)


class PerturbedPolicy:
    """``policy`` as a scenario's robot sees and executes it, called once per ΔT step of a rollout
    of R·n tests (R runs of the n test indices): it is asked every ``repeat`` steps, on noisy
    observations, and its action takes effect ``latency`` later (zero until the first arrives).
    U commands reach the true wheels through the nominal J."""

    def __init__(self, policy: Policy, scenario: Scenario, specs: Sequence[RobotSpec], n_tests: int, repeat: int, params: DiffDriveParams) -> None:
        self.policy, self.scenario, self.repeat, self.params = policy, scenario, repeat, params
        self.n_tests, self.n_runs = n_tests, len(specs)
        self.delay = int(round(scenario.latency / params.dt))
        self.noisy = scenario.obs_noise_xy > 0 or scenario.obs_noise_theta > 0
        self._noise_keys = rng.stream_keys(np.arange(n_tests), f"suite-noise/{scenario.name}/{SUITE_SEED}")
        self._sigma = np.array([scenario.obs_noise_theta, scenario.obs_noise_xy, scenario.obs_noise_xy])
        limits = np.stack([params.action_limits(s.input_type) if s.profile is Profile.BOUNDED else np.full(2, np.inf) for s in specs])
        self._limits = np.repeat(limits, n_tests, axis=0)
        self._convert_u = scenario.wheel_radius_scale != 1.0 or scenario.half_track_scale != 1.0
        self._is_u = np.repeat([s.input_type is InputType.U for s in specs], n_tests)
        self._true = plant(scenario, params)
        self.reset()

    def reset(self) -> None:
        """Start the rollout afresh: nothing pending, and the policy's own memory cleared."""
        self.step = 0
        self.queries = 0
        self._pending: list[tuple[int, np.ndarray]] = []
        self._applied: np.ndarray | None = None
        reset = getattr(self.policy, "reset", None)
        if reset is not None:
            reset()

    def __call__(self, states: np.ndarray) -> np.ndarray:
        if self.step % self.repeat == 0:
            observed = states
            if self.noisy:
                z = rng.normals(self._noise_keys, self.queries, 3)  # test i's draws, the same for every run
                observed = states + np.tile(z, (self.n_runs, 1)) * self._sigma
            self._pending.append((self.step + self.delay, self._executed(self.policy(observed))))
            self.queries += 1
        while self._pending and self._pending[0][0] <= self.step:
            self._applied = self._pending.pop(0)[1]
        self.step += 1
        return self._applied if self._applied is not None else np.zeros((len(states), 2))

    def _executed(self, action: np.ndarray) -> np.ndarray:
        """What reaches the environment: for U under a wheel mismatch, the command clipped to its
        limits, turned into wheel speeds through the nominal J and back through the true one."""
        if not self._convert_u or not self._is_u.any():
            return action
        command = np.clip(action, -self._limits, self._limits)
        true_u = wheels_to_body(body_to_wheels(command, self.params), self._true)
        return np.where(self._is_u[:, None], true_u, action)


def run_scenario(
    policy: Policy, scenario: Scenario, specs: Sequence[RobotSpec], n_tests: int, repeat: int = 1, params: DiffDriveParams = DEFAULT_PARAMS
) -> tuple[np.ndarray, list[Validation]]:
    """One batched rollout of every run (``specs[r]``, run-major in ``policy``) through one
    scenario; returns the start states and each run's tests."""
    starts = scenario.start_states(n_tests)
    perturbed = PerturbedPolicy(policy, scenario, specs, len(starts), repeat, params)
    return starts, validate_starts(perturbed, specs, np.tile(starts, (len(specs), 1)), plant(scenario, params))


def scenario_summary(scenario: Scenario, validations: Sequence[TestResults]) -> dict[str, Any]:
    """One scenario over one or more runs: rates and means with their 95 % intervals."""
    return {"scenario": scenario.name, "parameters": scenario.parameters()} | summary(validations)


def scenario_rows(scenario: Scenario, validation: Validation) -> dict[str, list]:
    """The columns of one run's tests of a scenario, one row per test, for its Parquet table."""
    rows = validation.rows()
    columns: dict[str, list] = {"scenario": [scenario.name] * len(rows)}
    for key, value in scenario.parameters().items():
        columns[key] = [value] * len(rows)
    for key in rows[0]:
        columns[key] = [row[key] for row in rows]
    return columns
