"""Validation tests and the four quality indicators of SPEC §4.

A test holds the states q_0 … q_N and the actions u_0 … u_{N−1} (as [ω, v] for both input
types). With k the step index:

    J_xy = 1/N Σ_{k=0..N} (x_k² + y_k²)          J_q  = 1/N Σ_{k=0..N} (θ_k² + x_k² + y_k²)
    J_qk = 1/N Σ_{k=0..N} (θ_k² + x_k² + y_k²)·k  J_a  = 1/N Σ_{k=0..N−1} (v_k² + ω_k²)

A test that leaves the world ends there (N is the steps it took) and is marked escaped; it
succeeds when its final state is in Q_s. Start states come from a fixed evaluation seed, so
every run of a store is validated on the same start states. The tests run on a
``ddrive.sim.simulator.Simulator`` (the kinematic one unless another factory is given); the suites
run them on a perturbed robot (``ddrive.sim.perturbations``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any, Protocol

import numpy as np

from ddrive import rng
from ddrive.sim.model import DEFAULT_PARAMS, DiffDriveParams, Spawn, distance, heading_error, start_states_from_uniforms
from ddrive.sim.perturbations import Perturbations
from ddrive.sim.rewards import in_goal
from ddrive.sim.rollout import Policy, Trajectories, rollout
from ddrive.sim.simulator import RobotSpec, SimulatorFactory

EVAL_SEED = 20220531
"""The seed of the validation start states, the same for every run."""
EVAL_STREAM = "eval-start"
DEFAULT_TESTS = 10
INDICATORS = ("J_xy", "J_q", "J_qk", "J_a")


def evaluation_start_states(n_tests: int, spawn: Spawn = Spawn.CIRCLE, params: DiffDriveParams = DEFAULT_PARAMS) -> np.ndarray:
    """The start states of validation tests 0 … n−1, (n, 3): test i's is the same in every run."""
    keys = np.repeat(rng.stream_keys([EVAL_SEED], EVAL_STREAM), n_tests)
    return start_states_from_uniforms(rng.uniforms(keys, np.arange(n_tests), 3), spawn, params)


def indicators(traj: Trajectories) -> dict[str, np.ndarray]:
    """J_xy, J_q, J_qk and J_a of each test, each (n,)."""
    n_steps = traj.lengths.astype(float)
    k = np.arange(traj.states.shape[1], dtype=float)
    squared_xy = traj.states[..., 1] ** 2 + traj.states[..., 2] ** 2
    squared_q = traj.states[..., 0] ** 2 + squared_xy
    squared_u = traj.omega_v[..., 0] ** 2 + traj.omega_v[..., 1] ** 2
    return {
        "J_xy": np.nansum(squared_xy, axis=1) / n_steps,
        "J_q": np.nansum(squared_q, axis=1) / n_steps,
        "J_qk": np.nansum(squared_q * k, axis=1) / n_steps,
        "J_a": np.nansum(squared_u, axis=1) / n_steps,
    }


@dataclass(frozen=True)
class Validation:
    """The validation tests of one policy."""

    start_states: np.ndarray
    trajectories: Trajectories
    indicators: dict[str, np.ndarray]
    final_d: np.ndarray
    final_alpha: np.ndarray
    success: np.ndarray
    escaped: np.ndarray

    def rows(self) -> list[dict]:
        """One dict per test, as in eval/tests.parquet."""
        out = []
        for i, start in enumerate(self.start_states):
            row = {"test": i, "start_theta": start[0], "start_x": start[1], "start_y": start[2], "N": int(self.trajectories.lengths[i])}
            row |= {name: float(values[i]) for name, values in self.indicators.items()}
            row |= {"final_d": float(self.final_d[i]), "final_alpha": float(self.final_alpha[i]), "success": bool(self.success[i]), "escaped": bool(self.escaped[i])}
            out.append({k: (float(v) if isinstance(v, np.floating) else v) for k, v in row.items()})
        return out

    def means(self) -> dict[str, Any]:
        """The mean of each indicator, the success and escape rates, and their 95 % intervals
        (``ddrive.evaluate.stats``: a bootstrap over the tests, Wilson's interval for the rates)."""
        return summary([self])


class TestResults(Protocol):
    """What a summary needs of a run's tests: each indicator's values, success and escape flags."""

    @property
    def indicators(self) -> dict[str, np.ndarray]: ...
    @property
    def success(self) -> np.ndarray: ...
    @property
    def escaped(self) -> np.ndarray: ...


def summary(validations: Sequence[TestResults], seeds: Sequence[object] | None = None) -> dict[str, Any]:
    """Means and rates over the tests of one or more runs, with 95 % intervals.

    Of one run, the intervals are about its tests: each indicator's mean with a bootstrap over
    them, each rate with Wilson's interval. Of several, the run is the unit (the seed, where
    ``seeds`` says which runs share one): each value is the mean of the runs' (seeds') own values,
    with a t-interval over them (``ddrive.evaluate.stats``), and ``<rate>_test_noise_ci95`` keeps
    Wilson's interval over the pooled tests as the within-run test noise alone."""
    from ddrive.evaluate.stats import mean_with_interval, rate_with_interval, seed_mean, seed_rate

    out: dict[str, Any] = {}
    several = len(validations) > 1
    for name in INDICATORS:
        values = [v.indicators[name] for v in validations]
        mean, interval = seed_mean(values, seeds) if several else mean_with_interval(values)
        out[f"mean_{name}"], out[f"mean_{name}_ci95"] = mean, list(interval)
    for key, flags in (("success", [v.success for v in validations]), ("escape", [v.escaped for v in validations])):
        pooled, wilson = rate_with_interval(np.concatenate(flags))
        rate, interval = seed_rate(flags, seeds) if several else (pooled, wilson)
        out[f"{key}_rate"], out[f"{key}_ci95"] = rate, list(interval)
        if several:
            out[f"{key}_test_noise_ci95"] = list(wilson)
    unit = {"interval_unit": "seed" if seeds is not None else "run"} if several else {}
    return out | {"tests": int(sum(len(v.success) for v in validations)), "runs": len(validations)} | unit


def validate(
    policy: Policy, spec: RobotSpec, n_tests: int = DEFAULT_TESTS, params: DiffDriveParams = DEFAULT_PARAMS, simulator: SimulatorFactory | None = None
) -> Validation:
    """Run ``n_tests`` noise-free tests of ``policy`` from the evaluation start states."""
    return validate_many(policy, [spec], n_tests, params, simulator)[0]


def validate_many(
    policy: Policy, specs: Sequence[RobotSpec], n_tests: int = DEFAULT_TESTS, params: DiffDriveParams = DEFAULT_PARAMS, simulator: SimulatorFactory | None = None
) -> list[Validation]:
    """Validate R policies at once: ``policy`` maps the states of all R·n tests, run-major
    (R·n, 3), to their actions; ``specs[r]`` is run r's robot."""
    starts = np.concatenate([evaluation_start_states(n_tests, spec.spawn, params) for spec in specs])
    return validate_starts(policy, specs, starts, params, simulator=simulator)


def validate_starts(
    policy: Policy, specs: Sequence[RobotSpec], starts: np.ndarray, params: DiffDriveParams = DEFAULT_PARAMS,
    perturbations: Perturbations | None = None, simulator: SimulatorFactory | None = None,
) -> list[Validation]:
    """Validate R policies from given start states (R·n, 3), run-major, n per run; the robot is
    ``params`` (what the policies assume) with ``perturbations`` (a suite's latency and wheel
    mismatch; None: the nominal robot)."""
    n_tests = len(starts) // len(specs)
    robots = [spec for spec in specs for _ in range(n_tests)]
    traj = rollout(policy, starts, robots, params.max_episode_steps, params, perturbations, simulator)
    out = []
    for r, spec in enumerate(specs):
        part = slice(r * n_tests, (r + 1) * n_tests)
        run_traj = Trajectories(*(getattr(traj, f.name)[part] for f in fields(Trajectories)))
        final = run_traj.states[np.arange(n_tests), run_traj.lengths]
        out.append(
            Validation(
                start_states=starts[part],
                trajectories=run_traj,
                indicators=indicators(run_traj),
                final_d=distance(final),
                final_alpha=heading_error(final),
                success=in_goal(final, spec.delta),
                escaped=run_traj.escaped,
            )
        )
    return out
