"""The league's controllers (issue 30): each against a known property, within the robot's limits,
its options checked; and the league report from a store, rebuilt from its tables alone."""

from __future__ import annotations

import importlib.util
import json
import math
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from ddrive.cli import app
from ddrive.errors import ConfigError
from ddrive.evaluate.controllers import CONTROLLERS, changed_options, controller_options, make_controller
from ddrive.evaluate.controllers.graceful import GracefulController, GracefulOptions, curvature
from ddrive.evaluate.controllers.mppi import MppiController, MppiOptions
from ddrive.evaluate.controllers.shared import GoalTolerance
from ddrive.evaluate.suites import run_scenario, scenarios
from ddrive.sim.env import RobotSpec
from ddrive.sim.model import DEFAULT_PARAMS, ROBOT_PRESETS, DiffDriveParams, InputType, euler_step, wrap_angle

runner = CliRunner()
HAS_CASADI = importlib.util.find_spec("casadi") is not None
needs_casadi = pytest.mark.skipif(not HAS_CASADI, reason="the nmpc controller needs CasADi (pip install 'ddrive[mpc]'; .ci/run installs it)")


def drive(policy, starts: np.ndarray, steps: int, params: DiffDriveParams = DEFAULT_PARAMS, input_type: InputType = InputType.U) -> np.ndarray:
    """The states of ``steps`` Euler steps of ``policy`` from ``starts``: (steps + 1, n, 3)."""
    from ddrive.sim.model import to_body

    states = [np.asarray(starts, dtype=float)]
    for _ in range(steps):
        states.append(euler_step(states[-1], to_body(policy(states[-1]), input_type, params), params.dt))
    return np.stack(states)


# --- graceful ---------------------------------------------------------------------------------------


def test_the_graceful_curvature_is_park_and_kuipers_law():
    """κ = −1/r·[k_δ(δ − atan(−k_φ φ)) + (1 + k_φ/(1 + (k_φ φ)²)) sin δ], worked by hand for
    r = 0.5, φ = 0.4, δ = −0.3 with k_φ = 3, k_δ = 2: 2·(−0.3 + atan 1.2) = 1.1521,
    (1 + 3/2.44)·sin(−0.3) = −0.6589, κ = −(0.4933)/0.5 = −0.9865."""
    options = GracefulOptions()
    kappa = curvature(np.array([0.5]), np.array([0.4]), np.array([-0.3]), options)[0]
    assert kappa == pytest.approx(-(2 * (-0.3 + math.atan(1.2)) + (1 + 3 / 2.44) * math.sin(-0.3)) / 0.5, rel=1e-12)
    assert kappa == pytest.approx(-0.9865, abs=1e-4)
    # on the line of sight, facing the target that faces away: a straight line
    assert curvature(np.array([1.0]), np.array([0.0]), np.array([0.0]), options)[0] == 0.0


def test_the_graceful_law_converges_to_the_pose_from_all_around_it():
    """The pure law (no rotations in place, no minimum speed, no goal checker) brings the robot to
    the target pose from starts all around it and with every heading, the setting of the paper's
    figures: position within 1 cm, heading within 3°, after 20 s."""
    options = GracefulOptions(initial_rotation=False, prefer_final_rotation=False, max_lookahead=2.0, v_linear_min=0.0, slowdown_radius=0.5, goal=GoalTolerance(0.0, 0.0))
    params = DiffDriveParams(v_max=0.5, omega_max=2.0, max_episode_steps=4000)
    bearings = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    starts = np.array([[h, math.cos(b), math.sin(b)] for b in bearings for h in (-2.0, 0.0, 2.0)])
    final = drive(GracefulController(InputType.U, params, options), starts, 4000, params)[-1]
    assert np.hypot(final[:, 1], final[:, 2]).max() < 0.01
    assert np.degrees(np.abs(wrap_angle(final[:, 0]))).max() < 3.0


def test_graceful_as_nav2_parks_rotates_in_place_first_and_stops_at_the_goal():
    """1 rad off the goal's direction, it first rotates in place toward it, at ω = 0.5 · 1 · π
    (rotation_scaling_factor · angle · ω_max); once parked within the goal tolerance, it sends zero."""
    controller = GracefulController(InputType.U, DEFAULT_PARAMS)
    omega, v = controller(np.array([[1.0, -0.8, 0.0]]))[0]  # at (−0.8, 0) heading 1 rad left of the goal
    assert v == 0.0 and omega == pytest.approx(-0.5 * 1.0 * math.pi, rel=1e-12)
    controller.reset()
    assert np.array_equal(controller(np.array([[0.1, 0.01, 0.0]])), [[0.0, 0.0]])


def test_graceful_beyond_the_lookahead_drives_toward_the_goal():
    """2 m away and facing the goal, the motion target is the path's pose 1 m ahead, facing along it:
    straight ahead at full speed, and it parks within the 4-s episode."""
    controller = GracefulController(InputType.U, DEFAULT_PARAMS)
    assert np.array_equal(controller(np.array([[0.0, -2.0, 0.0]])), [[0.0, 1.0]])
    final = drive(GracefulController(InputType.U, DEFAULT_PARAMS), np.array([[0.0, -2.0, 0.0], [0.3, 0.0, -1.8]]), 800)[-1]
    assert (np.hypot(final[:, 1], final[:, 2]) <= 0.05).all()


# --- MPPI ---------------------------------------------------------------------------------------------


def test_the_mppi_cost_decreases_in_closed_loop():
    """The weighted cost of its samples falls as it drives: the last tenth of the decisions cost
    less than a fifth of the first, on four starts."""
    options = MppiOptions()
    controller = MppiController(InputType.U, DEFAULT_PARAMS, options)
    starts = np.array([[0.5, -1.0, 0.0], [2.0, 0.0, 1.0], [-2.5, 0.7, -0.7], [0.0, 0.0, -1.0]])
    states, costs = starts, []
    for _ in range(60):  # 3 s of decisions, each held 10 steps of 5 ms
        action = controller(states)
        costs.append(controller.last_costs.copy())
        for _ in range(10):
            states = euler_step(states, action, DEFAULT_PARAMS.dt)
    costs = np.array(costs)
    assert (costs[-6:].mean(axis=0) < 0.2 * costs[:6].mean(axis=0)).all()
    assert np.hypot(states[:, 1], states[:, 2]).max() < 0.1


def test_mppi_is_seeded_per_test_so_a_batch_does_not_change_a_test():
    a, b = np.array([[0.3, -1.0, 0.2]]), np.array([[1.0, 0.5, 0.5]])
    alone = MppiController(InputType.U, DEFAULT_PARAMS)(a)
    batched = MppiController(InputType.U, DEFAULT_PARAMS)(np.concatenate([a, b]))
    assert np.array_equal(alone[0], batched[0])
    other_seed = MppiController(InputType.U, DEFAULT_PARAMS, MppiOptions(seed=1))(a)
    assert not np.array_equal(alone, other_seed)


# --- NMPC ---------------------------------------------------------------------------------------------


@needs_casadi
def test_the_nmpc_first_move_solves_the_one_step_problem_by_hand():
    """N = 1 from θ = 0, x = −0.5, y = 0: the cost (q + P)·(x₀ + T v)² / v_max² + r·((ω/ω_max)² + (v/v_max)²)
    has ω* = 0 and v* = −(q + P)·x₀·T / ((q + P)·T² + r); with r = 1: v* = 0.275 / 1.0275 = 0.26764.
    With r = 0.01 the unconstrained v* (7.3 m/s) is beyond v_max, and the bound holds: v* = 1."""
    from ddrive.evaluate.controllers.nmpc import NmpcController, NmpcOptions

    start = np.array([[0.0, -0.5, 0.0]])
    for r, expected in ((1.0, 11 * 0.5 * 0.05 / (11 * 0.05**2 + 1.0)), (0.01, 1.0)):
        options = NmpcOptions(horizon=1, position_weight=1.0, terminal_position_weight=10.0, heading_weight=0.0, terminal_heading_weight=0.0, control_weight=r, tol=1e-10, goal=GoalTolerance(0.0, 0.0))
        omega, v = NmpcController(InputType.U, DEFAULT_PARAMS, options)(start)[0]
        assert omega == pytest.approx(0.0, abs=1e-7)
        assert v == pytest.approx(expected, abs=1e-7)


@needs_casadi
@pytest.mark.parametrize("latency", [0.01, 0.05, 0.1])
def test_the_nmpc_predicts_through_a_known_latency(latency):
    """At each decision it predicts where the robot will be when the command reaches the wheels:
    the state the kinematic simulator, delaying every command by the latency, is in at that step."""
    from ddrive.evaluate.controllers.nmpc import NmpcController, NmpcOptions
    from ddrive.sim.perturbations import Latency, Perturbations
    from ddrive.sim.rollout import held_policy, rollout

    controller = NmpcController(InputType.U, DEFAULT_PARAMS, NmpcOptions(latency=latency, horizon=5))
    predictions = []

    def deciding(states):
        predictions.append(controller.predicted(states))
        return controller(states)

    delay = round(latency / DEFAULT_PARAMS.dt)
    perturbations = Perturbations(latency=Latency(delay, delay))
    traj = rollout(held_policy(deciding, 10), np.array([[0.2, -0.8, 0.3]]), [RobotSpec("U", "c1", 1.0)], 200, DEFAULT_PARAMS, perturbations)
    for c, predicted in enumerate(predictions[:15]):
        assert np.allclose(predicted[0], traj.states[0, 10 * c + delay], atol=1e-12), c


# --- every controller ----------------------------------------------------------------------------------


class Recorder:
    """A policy that keeps what the policy it wraps returned."""

    def __init__(self, policy) -> None:
        self.policy, self.outputs = policy, []

    def reset(self) -> None:
        getattr(self.policy, "reset", lambda: None)()

    def __call__(self, states):
        out = self.policy(states)
        self.outputs.append(np.array(out))
        return out


@pytest.mark.parametrize("name", [n for n in CONTROLLERS if n != "nmpc" or HAS_CASADI])
@pytest.mark.parametrize("robot", ["paper", "turtlebot3-burger"])
@pytest.mark.parametrize("input_type", ["U", "Omega"])
def test_every_controller_commands_within_the_robot_limits(name, robot, input_type):
    """What the controller returns (not what the simulator clips it to) is within the action
    limits, on starts far and near, noisy and late."""
    params, kind = ROBOT_PRESETS[robot], InputType.parse(input_type)
    limits = params.action_limits(kind)
    for scenario in scenarios("robustness", ["radius-2.0", "obs-noise-1cm-1deg", "latency-100ms"]):
        recorder = Recorder(make_controller(name, kind, params))
        run_scenario(recorder, scenario, [RobotSpec(kind, "c1", 1.0)], 3 if name == "nmpc" else 6, 1, params)
        outputs = np.concatenate(recorder.outputs)
        assert np.isfinite(outputs).all()
        assert (np.abs(outputs) <= limits * (1 + 1e-12)).all(), (name, scenario.name)


@pytest.mark.parametrize("name", [n for n in CONTROLLERS if n != "nmpc" or HAS_CASADI])
def test_every_controller_parks_the_nominal_tests(name):
    """Correctness first (issue 30): on the nominal scenario every controller parks its tests, on
    the paper robot with either input and on the Burger."""
    for robot, input_type in (("paper", "U"), ("paper", "Omega"), ("turtlebot3-burger", "U")):
        params, kind = ROBOT_PRESETS[robot], InputType.parse(input_type)
        n = 4 if name == "nmpc" else 12
        _, (validation,) = run_scenario(make_controller(name, kind, params), scenarios("robustness", ["nominal"])[0], [RobotSpec(kind, "c1", 1.0)], n, 1, params)
        assert validation.success.all(), (name, robot, input_type, validation.final_d)


def test_controller_options_are_typed_and_checked():
    assert controller_options("mppi", {"samples": "64", "goal.xy": "0.02"}).samples == 64
    assert controller_options("mppi", {"goal.xy": "0.02"}).goal.xy == 0.02
    assert changed_options("mppi", {"samples": "64", "temperature": "0.3"}) == {"samples": 64}
    assert controller_options("graceful", {"initial_rotation": "off"}).initial_rotation is False
    for settings, message in (({"samplez": "3"}, "samplez"), ({"samples": "1.5"}, "whole number"), ({"temperature": "-1"}, "temperature"),
                              ({"goal": "1"}, "group"), ({"initial_rotation": "maybe"}, "true or false"), ({"period": "0.052"}, "period")):
        with pytest.raises(ConfigError, match=message):
            make_controller("mppi" if "initial" not in next(iter(settings)) else "graceful", InputType.U, DEFAULT_PARAMS, settings)
    with pytest.raises(ConfigError, match="temperature"):
        controller_options("mppi", {"temperature": "nan"})


def test_eval_takes_controller_options_and_keeps_changed_ones_apart(tmp_path):
    result = runner.invoke(app, ["eval", "--controller", "mppi", "-O", "samples=32", "--delta", "1.0", "--tests", "2", "--store", str(tmp_path), "--json"])
    assert result.exit_code == 0, result.output
    folders = [p.name for p in (tmp_path / "controllers").iterdir()]
    assert len(folders) == 1 and folders[0].startswith("mppi-") and folders[0] != "mppi-U-d1.0"
    record = json.loads((tmp_path / "controllers" / folders[0] / "controller.json").read_text())
    assert record["options"] == {"samples": 32}
    bad = runner.invoke(app, ["eval", "--controller", "mppi", "-O", "samples", "--store", str(tmp_path)])
    assert bad.exit_code == 2 and "KEY=VALUE" in bad.output and "Traceback" not in bad.output
    lonely = runner.invoke(app, ["eval", "-O", "samples=3", "--store", str(tmp_path)])
    assert lonely.exit_code == 2 and "--controller" in lonely.output


# --- the league report ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def league_store(tmp_path_factory):
    """A store with one short run of the recommended recipe per input type."""
    store = tmp_path_factory.mktemp("league-store")
    for input_type in ("U", "Omega"):
        trained = runner.invoke(app, ["train", "--recipe", "recommended", "--input", input_type, "--delta", "1.0", "--steps", "300", "--store", str(store), "--engine", "torch", "--json"])
        assert trained.exit_code == 0, trained.output
    return store


@pytest.fixture(scope="module")
def league_folder(league_store, tmp_path_factory):
    """The store's league at 3 tests per scenario with the two cheap controllers and MPPI."""
    from ddrive.report.league import build_from, export_tables
    from ddrive.store.files import Store

    store = league_store
    out = tmp_path_factory.mktemp("league") / "paper"
    export_tables(Store(store), out, "paper", 1.0, 3, {"mppi": 2}, ("aicardi", "graceful", "mppi"), commands=["ddrive report --league --store STORE --out OUT"])
    build_from(out)
    return out


def test_the_league_runs_every_competitor_from_the_same_starts(league_folder):
    import pyarrow.parquet as pq

    t = pq.read_table(league_folder / "tables" / "league-tests.parquet").to_pandas()
    assert set(t["label"]) == {"recommended", "aicardi", "graceful", "mppi"}
    assert set(t["scenario"]) == {s.name for s in scenarios("robustness")}
    counts = t.groupby(["label", "input_type", "scenario"]).size()
    assert (counts.xs("mppi", level="label") == 2).all() and (counts.drop("mppi", level="label") == 3).all()
    for _, group in t.groupby(["scenario", "test"]):
        assert group[["start_theta", "start_x", "start_y"]].nunique().max() == 1
    expected = {s.name: s.start_states(3) for s in scenarios("robustness")}
    row = t[(t.label == "aicardi") & (t.scenario == "radius-2.0") & (t.test == 2)].iloc[0]
    assert [row.start_theta, row.start_x, row.start_y] == list(expected["radius-2.0"][2])
    assert t[t.success].time_to_goal.notna().all()  # a test that ends in the region has entered it
    report = json.loads((league_folder / "league.json").read_text())
    assert all(section["common_starts"] for section in report["sections"])
    costs = pq.read_table(league_folder / "tables" / "league-costs.parquet").to_pandas()
    assert {"onnxruntime", "c", "numpy"} <= set(costs.runtime) and set(costs.batch) == {1, 1000}


def test_the_league_time_to_goal_and_smoothness_are_what_the_tests_did(league_folder):
    """The aicardi rows against a rollout of its own: the first step in the goal region × ΔT, and
    the mean absolute change of the action per step over the limits."""
    import pyarrow.parquet as pq

    from ddrive.sim.rewards import in_goal

    t = pq.read_table(league_folder / "tables" / "league-tests.parquet").to_pandas()
    row = t[(t.label == "aicardi") & (t.input_type == "U") & (t.scenario == "nominal") & (t.test == 0)].iloc[0]
    _, (validation,) = run_scenario(make_controller("aicardi", InputType.U, DEFAULT_PARAMS), scenarios("robustness", ["nominal"])[0], [RobotSpec("U", "c1", 1.0)], 3, 1)
    states, actions, n = validation.trajectories.states[0], validation.trajectories.actions[0], int(validation.trajectories.lengths[0])
    first = next(k for k in range(n + 1) if in_goal(states[k], 1.0))
    assert row.time_to_goal == pytest.approx(first * 0.005, abs=1e-12)
    change = sum(abs(actions[k, j] - actions[k - 1, j]) / DEFAULT_PARAMS.action_limits("U")[j] for k in range(1, n) for j in range(2)) / 2 / n
    assert row.smoothness == pytest.approx(change, rel=1e-9)


def test_the_league_rebuilds_from_its_tables_and_refuses_damaged_ones(league_folder, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(league_folder, copy)
    rebuilt = runner.invoke(app, ["report", "--from", str(copy), "--out", str(tmp_path / "rebuilt")])
    assert rebuilt.exit_code == 0, rebuilt.output
    assert (tmp_path / "rebuilt" / "league.md").read_bytes() == (league_folder / "league.md").read_bytes()
    assert (tmp_path / "rebuilt" / "league.json").read_bytes() == (league_folder / "league.json").read_bytes()
    table = copy / "tables" / "league-tests.parquet"
    table.write_bytes(table.read_bytes()[: len(table.read_bytes()) // 2])
    damaged = runner.invoke(app, ["report", "--from", str(copy), "--out", str(tmp_path / "again")])
    assert damaged.exit_code == 4 and "Traceback" not in damaged.output
    manifest = copy / "tables" / "manifest.json"
    shutil.copy(league_folder / "tables" / "league-tests.parquet", table)
    manifest.write_text(manifest.read_text().replace('"paper"', '"mars-rover"'))
    wrong = runner.invoke(app, ["report", "--from", str(copy), "--out", str(tmp_path / "again")])
    assert wrong.exit_code == 4 and "robot" in wrong.output


def test_the_league_refuses_a_store_without_the_recipe(tmp_path):
    result = runner.invoke(app, ["report", "--league", "--store", str(tmp_path), "--out", str(tmp_path / "out"), "--tests", "2"])
    assert result.exit_code != 0 and "recommended" in result.output and "Traceback" not in result.output
    both = runner.invoke(app, ["report", "--league", "--recipes", "--store", str(tmp_path)])
    assert both.exit_code == 2


def test_the_docs_list_every_option_of_every_controller():
    """docs/league.md documents each controller's options with their defaults."""
    from dataclasses import fields
    from pathlib import Path

    text = (Path(__file__).parent.parent / "docs" / "league.md").read_text()
    for name, (_, options) in CONTROLLERS.items():
        for f in fields(options):
            if f.name == "goal":
                assert "`goal.xy`" in text and "`goal.yaw`" in text
            else:
                assert f"`{f.name}`" in text, (name, f.name)


def test_nmpc_without_casadi_says_how_to_install_it(monkeypatch, tmp_path):
    monkeypatch.setitem(__import__("sys").modules, "casadi", None)  # import casadi raises ImportError
    result = runner.invoke(app, ["eval", "--controller", "nmpc", "--tests", "1", "--store", str(tmp_path)])
    assert result.exit_code == 2 and "ddrive[mpc]" in result.output and "Traceback" not in result.output


def test_a_controller_suite_holds_the_controller_as_a_run_is_held(tmp_path):
    """``ddrive eval --controller mppi --suite`` decides every 50 ms, and its c-th decision sees
    the scenario's c-th noise draw, as a run's c-th decision does: the same tests as a rollout of
    the controller with ``repeat`` = its period."""
    from ddrive.evaluate.controllers import controller_policy
    from ddrive.runs.suite_runs import evaluate_controller_suite
    from ddrive.store.files import Store

    decider, repeat = controller_policy("mppi", InputType.U, DEFAULT_PARAMS)
    assert repeat == 10
    scenario = scenarios("robustness", ["obs-noise-1cm-1deg"])[0]
    _, (expected,) = run_scenario(decider, scenario, [RobotSpec("U", "c1", 1.0)], 3, repeat)
    result = evaluate_controller_suite("mppi", "U", 1.0, Store(tmp_path), "robustness", 3, [scenario.name])
    import pyarrow.parquet as pq

    table = pq.read_table(result.paths[0]).to_pandas()
    assert np.array_equal(table["J_xy"].to_numpy(), expected.indicators["J_xy"])


def test_a_killed_league_resumes_from_the_competitors_it_finished(league_store, tmp_path, monkeypatch):
    """Each competitor's rows are kept as they are done: a league killed in its second competitor
    runs only the ones left when started again, and its tables are those of a league run whole."""
    from ddrive.report import league
    from ddrive.store.files import Store

    calls = {"n": 0, "fail_at": 12}
    real = league.run_scenario

    def counting(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == calls["fail_at"]:
            raise KeyboardInterrupt  # killed in the second competitor's first scenario
        return real(*args, **kwargs)

    monkeypatch.setattr(league, "run_scenario", counting)
    settings = {"robot": "paper", "delta": 1.0, "tests": 2, "controllers": ("aicardi", "graceful")}
    with pytest.raises(KeyboardInterrupt):
        league.export_tables(Store(league_store), tmp_path / "killed", **settings)
    assert len(list((tmp_path / "killed" / league.PARTS).iterdir())) == 1
    calls.update(n=0, fail_at=-1)
    league.export_tables(Store(league_store), tmp_path / "killed", **settings)
    competitors = 2 + 2 * 2  # the two learned runs, and each controller on both inputs
    assert calls["n"] == (competitors - 1) * len(scenarios("robustness"))
    assert not (tmp_path / "killed" / league.PARTS).exists()
    league.export_tables(Store(league_store), tmp_path / "whole", **settings)
    for name in ("league-tests.parquet", "manifest.json"):
        assert (tmp_path / "killed" / "tables" / name).read_bytes() == (tmp_path / "whole" / "tables" / name).read_bytes()
