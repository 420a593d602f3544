"""Scenario suites and intervals: known interval values, every perturbation's physics, equality
with validation when nothing is perturbed, the suite's own start states, artifacts, bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from ddrive.cli import app
from ddrive.evaluate.controllers import AicardiController
from ddrive.evaluate.indicators import evaluation_start_states, validate_starts
from ddrive.evaluate.stats import bootstrap_means, mean_with_interval, wilson_interval
from ddrive.evaluate.suites import ROBUSTNESS, SUITES, Scenario, plant, region_grid, run_scenario, scenarios
from ddrive.learn.config import TrainConfig
from ddrive.learn.policy import ActorPolicy
from ddrive.learn.recipes import recipe_fields
from ddrive.pipeline import TrainOptions, evaluate_run, load_actor, train
from ddrive.sim.env import RobotSpec
from ddrive.sim.model import DEFAULT_PARAMS, InputType
from ddrive.sim.rollout import constant_policy, held_policy
from ddrive.store.files import Store, read_run_json
from ddrive.store.record import RunRecord

runner = CliRunner()
Z = 1.959963984540054  # the 97.5 % quantile of the standard normal


def _wilson_by_hand(k: int, n: int) -> tuple[float, float]:
    p = k / n
    centre = (p + Z**2 / (2 * n)) / (1 + Z**2 / n)
    half = Z / (1 + Z**2 / n) * math.sqrt(p * (1 - p) / n + Z**2 / (4 * n**2))
    return centre - half, centre + half


@pytest.mark.parametrize(("k", "n", "low", "high"), [(10, 10, 0.7225, 1.0), (0, 10, 0.0, 0.2775), (500, 1000, 0.4691, 0.5309)])
def test_wilson_intervals_have_their_known_values(k, n, low, high):
    lo, hi = wilson_interval(k, n)
    assert (lo, hi) == pytest.approx((low, high), abs=1e-4)
    assert (lo, hi) == pytest.approx(_wilson_by_hand(k, n), abs=1e-12)


def test_the_bootstrap_resamples_runs_then_tests():
    from scipy.stats import bootstrap

    values = np.random.default_rng(3).exponential(size=200)
    ours = mean_with_interval([values])[1]
    theirs = bootstrap((values,), np.mean, method="percentile", random_state=np.random.default_rng(4)).confidence_interval
    assert ours == pytest.approx((theirs.low, theirs.high), rel=0.05)  # one run: scipy's percentile bootstrap
    assert mean_with_interval([np.full(50, 2.0), np.full(50, 2.0)]) == (2.0, (2.0, 2.0))
    # Two seeds that learned differently: the interval spans the spread between them, not only the tests' noise.
    seeds = [np.full(500, 1.0) + 0.01 * np.arange(500) % 0.02, np.full(500, 3.0)]
    mean, (lo, hi) = mean_with_interval(seeds)
    assert mean == pytest.approx(2.0, abs=0.01) and lo <= 1.01 and hi >= 2.99
    replicates = bootstrap_means(seeds)
    assert set(np.round(replicates, 0)) <= {1.0, 2.0, 3.0}


def test_the_suites_have_the_named_scenarios_and_refuse_others():
    assert [s.name for s in SUITES["robustness"]] == [
        "nominal", "radius-0.5", "radius-1.5", "radius-2.0", "disk", "wheel-radius+5%", "half-track+5%",
        "obs-noise-1cm-1deg", "latency-10ms", "latency-50ms", "latency-100ms",
    ]
    with pytest.raises(Exception, match="unknown suite 'x'"):
        scenarios("x")
    with pytest.raises(Exception, match="unknown scenario of suite robustness 'radius-3'"):
        scenarios("robustness", ["radius-3"])


def test_start_states_are_the_suites_own_and_where_they_should_be():
    validation = evaluation_start_states(1000)
    nominal = ROBUSTNESS[0].start_states(1000)
    distances = np.linalg.norm(nominal[:, None, :] - validation[None, :, :], axis=2)
    assert distances.min() > 1e-6  # never one of the validation's start states
    for scenario in ROBUSTNESS:
        starts = scenario.start_states(1000)
        radius = np.hypot(starts[:, 1], starts[:, 2])
        if scenario.starts == "circle":
            np.testing.assert_allclose(radius, scenario.radius)
        else:
            assert radius.max() <= 1 and abs(np.median(radius) - math.sqrt(0.5)) < 0.05  # uniform area
        assert starts[:, 0].min() >= -math.pi and starts[:, 0].max() < math.pi
    assert np.array_equal(ROBUSTNESS[5].start_states(50), ROBUSTNESS[0].start_states(50))  # a perturbation starts where nominal does
    grid = region_grid()
    assert len(grid) >= 19 * 19 * 8 and np.abs(grid[:, 1:]).max() <= 2.25
    spacing = np.diff(np.unique(grid[:, 1]))
    assert spacing.max() <= 0.25 + 1e-12 and len(np.unique(grid[:, 0])) >= 8


def _controller_run(scenario: Scenario, input_type: str, n: int = 6):
    spec = RobotSpec(InputType(input_type), "c1", 1.0)
    return run_scenario(AicardiController(input_type), scenario, [spec], n)[1][0]


@pytest.mark.parametrize("name", ["wheel-radius+5%", "half-track+5%", "obs-noise-1cm-1deg", "latency-10ms", "latency-50ms", "latency-100ms"])
@pytest.mark.parametrize("input_type", ["U", "Omega"])
def test_every_perturbation_changes_the_trajectories_from_the_same_starts(name, input_type):
    scenario = dict((s.name, s) for s in ROBUSTNESS)[name]
    nominal, perturbed = _controller_run(ROBUSTNESS[0], input_type), _controller_run(scenario, input_type)
    np.testing.assert_array_equal(nominal.start_states, perturbed.start_states)
    gap = np.nanmax(np.abs(np.nan_to_num(perturbed.trajectories.states[:, :50]) - np.nan_to_num(nominal.trajectories.states[:, :50])))
    assert gap > 1e-4, f"{name} did not change the trajectories"


@pytest.mark.parametrize("input_type", ["U", "Omega"])
def test_model_mismatch_has_the_physics_of_the_true_wheels(input_type):
    """A constant command through the nominal J, executed by the true one: with 5 % larger wheels
    both ω and v are 5 % larger; with a 5 % wider track ω is 5 % smaller and v unchanged."""
    command = [0.8, 0.4] if input_type == "U" else [20.0, 10.0]
    spec = RobotSpec(InputType(input_type), "c1", 1.0)
    start = np.array([[0.3, 0.5, -0.2]])

    def first_step(scenario: Scenario) -> np.ndarray:
        traj = validate_starts(constant_policy(command), [spec], start, DEFAULT_PARAMS, scenario.perturbations())[0].trajectories
        return traj.omega_v[0, 0]

    nominal = first_step(ROBUSTNESS[0])
    np.testing.assert_allclose(first_step(Scenario("r", wheel_radius_scale=1.05)), nominal * 1.05, rtol=1e-12)
    np.testing.assert_allclose(first_step(Scenario("b", half_track_scale=1.05)), [nominal[0] / 1.05, nominal[1]], rtol=1e-12)
    # the true robot of a fixed mismatch (its wheels, and U limits widened to what they reach)
    true = plant(Scenario("r", wheel_radius_scale=1.05, half_track_scale=0.95), DEFAULT_PARAMS)
    assert (true.wheel_radius, true.half_track) == (DEFAULT_PARAMS.wheel_radius * 1.05, DEFAULT_PARAMS.half_track * 0.95)
    assert true.v_max == DEFAULT_PARAMS.v_max * 1.05 / 0.95 and true.action_limits("Omega")[0] == DEFAULT_PARAMS.action_limits("Omega")[0]


def test_latency_holds_still_until_the_first_action_arrives_and_noise_touches_only_observations():
    spec = RobotSpec(InputType.U, "c1", 1.0)
    for scenario, still in ((Scenario("l", latency=0.05), 10), (Scenario("l2", latency=0.1), 20)):
        states = _controller_run(scenario, "U", 3).trajectories.states
        assert np.array_equal(states[:, still], states[:, 0]) and not np.array_equal(states[:, still + 1], states[:, 0])
    # the robot's own state stays exact: a policy that ignores its input drives the same path with or without noise
    quiet = run_scenario(constant_policy([0.5, 0.3]), ROBUSTNESS[0], [spec], 4)[1][0]
    noisy = run_scenario(constant_policy([0.5, 0.3]), dict((s.name, s) for s in ROBUSTNESS)["obs-noise-1cm-1deg"], [spec], 4)[1][0]
    np.testing.assert_array_equal(quiet.trajectories.states, noisy.trajectories.states)


@pytest.fixture(scope="module")
def held_run(tmp_path_factory):
    store = Store(tmp_path_factory.mktemp("suites"))
    config = TrainConfig(steps=300, delta=1.0, **recipe_fields("paper+repeat"))
    result = train(config, store, TrainOptions(checkpoint_every=300))
    evaluate_run(result.run_id, store, 4)
    return store, result, config


def test_a_suite_without_perturbation_is_the_validation_on_the_same_starts(held_run):
    """Nothing perturbed and nothing delayed: the suite's closed loop, held actions included, is
    the validation's, number for number."""
    store, result, config = held_run
    actor = ActorPolicy(config, load_actor(result.path, RunRecord.read(result.path)))
    starts, suite = run_scenario(actor, ROBUSTNESS[0], [config.robot_spec], 25, config.action_repeat)
    plain = validate_starts(held_policy(actor, config.action_repeat), [config.robot_spec], starts)[0]
    np.testing.assert_array_equal(suite[0].trajectories.states, plain.trajectories.states)
    assert all(np.array_equal(suite[0].indicators[k], plain.indicators[k]) for k in plain.indicators)


def test_the_cli_runs_a_suite_writes_checksummed_rows_and_prints_intervals(held_run, tmp_path):
    import pyarrow.parquet as pq

    store, result, _ = held_run
    args = ["eval", result.run_id, "--store", str(store.root), "--suite", "robustness", "--tests", "20", "--json"]
    out = runner.invoke(app, args)
    assert out.exit_code == 0, out.output
    report = json.loads(out.stdout)
    assert report["suite"] == "robustness" and [s["scenario"] for s in report["scenarios"]] == [s.name for s in ROBUSTNESS]
    for s in report["scenarios"]:
        assert s["tests"] == 20 and len(s["success_ci95"]) == 2 and s["success_ci95"][0] <= s["success_rate"] <= s["success_ci95"][1]
        assert s["mean_J_xy_ci95"][0] <= s["mean_J_xy"] <= s["mean_J_xy_ci95"][1] and "escape_ci95" in s
    record = read_run_json(result.path)
    entry = record["artifacts"]["eval/suite-robustness.parquet"]
    table = pq.read_table(result.path / "eval/suite-robustness.parquet")
    assert table.num_rows == 20 * 11 and set(table["scenario"].to_pylist()) == {s.name for s in ROBUSTNESS}
    assert {"latency", "wheel_radius_scale", "obs_noise_xy", "radius", "J_xy", "success"} <= set(table.column_names)
    assert entry["bytes"] == (result.path / "eval/suite-robustness.parquet").stat().st_size
    assert record["suites"]["robustness"]["tests_per_scenario"] == 20 and record["eval"]["tests"] == 4  # the validation is untouched
    verify = runner.invoke(app, ["store", "verify", "--store", str(store.root)])
    assert verify.exit_code == 0
    controller = runner.invoke(app, ["eval", "--controller", "aicardi", "--input", "U", "--delta", "1.0", "--store", str(store.root), "--suite", "region", "--json"])
    assert controller.exit_code == 0, controller.output
    assert json.loads(controller.stdout)["scenarios"][0]["tests"] == len(region_grid())


def test_bad_suite_input_is_one_line_writes_nothing(held_run, tmp_path):
    store, result, _ = held_run
    failed = train(TrainConfig(steps=300, critic_lr=1e30, actor_lr=1e30), Store(tmp_path / "f"))
    cases = [
        (["eval", result.run_id, "--suite", "nope"], 2, "unknown suite 'nope'; allowed: 'robustness', 'region'"),
        (["eval", result.run_id, "--suite-seed", "5"], 2, "--suite-seed seeds a suite's start states: give --suite too"),
        (["eval", result.run_id, "--suite", "robustness", "--suite-seed", "-1"], 2, "the suite seed must be a whole number from 0 to 9223372036854775807, got -1"),
        (["eval", result.run_id, "--suite", "robustness", "--scenario", "latency-1s"], 2, "unknown scenario of suite robustness 'latency-1s'"),
        (["eval", result.run_id, "--suite", "robustness", "--tests", "0"], 2, "tests must be between 1 and 100000, got 0"),
        (["eval", result.run_id, "--scenario", "nominal"], 2, "give --suite too"),
    ]
    before = read_run_json(result.path)
    for args, code, message in cases:
        out = runner.invoke(app, [*args, "--store", str(store.root)])
        assert out.exit_code == code and message in out.stderr, out.output
        assert len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.output
    assert read_run_json(result.path)["artifacts"] == before["artifacts"]
    not_done = runner.invoke(app, ["eval", failed.run_id, "--suite", "robustness", "--store", str(tmp_path / "f")])
    assert not_done.exit_code == 3 and "has no trained actor" in not_done.stderr
    assert not list((tmp_path / "f").rglob("suite-*.parquet"))


def test_another_suite_seed_draws_other_starts_and_noise_and_keeps_both_results(held_run):
    from ddrive.evaluate.suites import SUITE_SEED, scenario_noise, suite_key

    nominal, noisy = ROBUSTNESS[0], ROBUSTNESS[7]
    assert np.array_equal(nominal.start_states(30, SUITE_SEED), nominal.start_states(30))  # the default is the seed the recipes were chosen on
    other = nominal.start_states(30, 7)
    assert np.linalg.norm(other - nominal.start_states(30), axis=1).min() > 1e-6 and np.allclose(np.hypot(other[:, 1], other[:, 2]), 1.0)
    assert not np.array_equal(scenario_noise(noisy, 5, 1, 7)(0), scenario_noise(noisy, 5, 1)(0))
    assert suite_key("robustness") == "robustness" and suite_key("robustness", 7) == "robustness-seed7"
    store, result, _ = held_run
    for seed in (None, 7):
        args = ["eval", result.run_id, "--store", str(store.root), "--suite", "robustness", "--scenario", "nominal", "--tests", "12", "--json"]
        out = runner.invoke(app, args + ([] if seed is None else ["--suite-seed", str(seed)]))
        assert out.exit_code == 0, out.output
        assert json.loads(out.stdout)["seed"] == (SUITE_SEED if seed is None else seed)
    record = read_run_json(result.path)
    assert {"eval/suite-robustness.parquet", "eval/suite-robustness-seed7.parquet"} <= set(record["artifacts"])
    assert record["suites"]["robustness-seed7"]["seed"] == 7 and record["suites"]["robustness"]["seed"] == SUITE_SEED
    assert runner.invoke(app, ["store", "verify", "--store", str(store.root)]).exit_code == 0
    import pyarrow.parquet as pq

    assert runner.invoke(app, ["store", "index", "--store", str(store.root)]).exit_code == 0
    index = pq.read_table(store.root / "index" / "suites.parquet").to_pandas()
    mine = index[index.run_id == result.run_id]
    assert {"robustness", "robustness-seed7"} <= set(mine.suite) and (mine[mine.suite == "robustness-seed7"].scenario == "nominal").all()


@pytest.fixture(scope="module")
def held_out_store(tmp_path_factory):
    """Seeds 10 and 11 of one recipe, on the torch engine and (where it runs) the native one, each through
    the robustness suite at suite seed 99."""
    from ddrive.learn.native import unavailable_reason
    from ddrive.pipeline import train_population

    store = Store(tmp_path_factory.mktemp("held_out"))
    engines = ["torch"] + (["native"] if unavailable_reason() is None else [])
    configs = [TrainConfig(steps=300, delta=1.0, seed=s, engine=e, **recipe_fields("paper+repeat")) for e in engines for s in (10, 11)]
    for result in train_population([c for c in configs if c.engine == "torch"], store) + train_population([c for c in configs if c.engine != "torch"], store):
        evaluate_run(result.run_id, store, 4)
    runs = [c.run_id for c in configs]
    out = runner.invoke(app, ["eval", *runs, "--store", str(store.root), "--suite", "robustness", "--tests", "8", "--suite-seed", "99"])
    assert out.exit_code == 0, out.output
    return store, configs


def test_a_held_out_report_rebuilds_from_its_tables_alone_byte_for_byte(held_out_store, tmp_path):
    import shutil

    import pyarrow.parquet as pq

    store, configs = held_out_store
    folder = tmp_path / "held-out"
    made = runner.invoke(app, ["report", "--held-out", "--suite-seed", "99", "--store", str(store.root), "--out", str(folder), "--json"])
    assert made.exit_code == 0, made.output
    judged = json.loads(made.stdout)
    assert judged["seeds"] == [10, 11] and judged["engines"] == sorted({c.engine for c in configs})
    nominal = next(c for c in judged["success"] if c["scenario"] == "nominal" and c["engine"] == "torch" and c["input_type"] == "U")
    by_seed = []
    for config in (c for c in configs if c.engine == "torch"):
        table = pq.read_table(store.run_dir(config.run_id) / "eval/suite-robustness-seed99.parquet").to_pandas()
        by_seed.append(table[table.scenario == "nominal"].success.mean())
    assert nominal["success"] == pytest.approx(np.mean(by_seed)) and nominal["seeds"] == 2 and nominal["tests"] == 16
    assert nominal["controller"] is not None and nominal["target"] == 0.99 and nominal["ci95"][0] <= nominal["success"] <= nominal["ci95"][1]
    if len(judged["engines"]) == 2:
        assert len(judged["engine_differences"]) == 11 and all("p_holm" in d for d in judged["engine_differences"])
    copy = tmp_path / "copy"
    shutil.copytree(folder / "tables", copy / "tables")  # only the tables: no store, no runs
    rebuilt = runner.invoke(app, ["report", "--from", str(copy)])
    assert rebuilt.exit_code == 0, rebuilt.output
    assert (copy / "report.md").read_bytes() == (folder / "report.md").read_bytes()
    assert (copy / "report.json").read_bytes() == (folder / "report.json").read_bytes()
    text = (folder / "report.md").read_text()
    assert "ddrive report --from OUT" in text and str(tmp_path) not in text and "--out OUT" in text


def _damage(folder, name, change):
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pq.read_table(folder / "tables" / name)
    pq.write_table(change(table, pa), folder / "tables" / name, compression="zstd")


@pytest.fixture(scope="module")
def held_out_folder(held_out_store, tmp_path_factory):
    store, _ = held_out_store
    source = tmp_path_factory.mktemp("held_out_report")
    assert runner.invoke(app, ["report", "--held-out", "--suite-seed", "99", "--store", str(store.root), "--out", str(source)]).exit_code == 0
    return source


@pytest.mark.parametrize(
    "case",
    ["not parquet", "null success", "unknown scenario", "markdown in a label", "no learned tests", "a selection seed", "manifest command",
     "negative indicator", "a test twice", "huge seeds", "controller as a list"],
)
def test_a_damaged_held_out_folder_is_refused_in_one_line_and_writes_nothing(held_out_folder, tmp_path, case):
    import shutil

    source = held_out_folder
    folder = tmp_path / "copy"
    shutil.copytree(source / "tables", folder / "tables")
    column = lambda t, pa, name, values: t.set_column(t.column_names.index(name), name, pa.array(values, type=t.schema.field(name).type))  # noqa: E731
    if case == "not parquet":
        (folder / "tables" / "suite-tests.parquet").write_bytes(b"PAR1 not really")
    elif case == "null success":
        _damage(folder, "suite-tests.parquet", lambda t, pa: column(t, pa, "success", [None] + t["success"].to_pylist()[1:]))
    elif case == "unknown scenario":
        _damage(folder, "suite-tests.parquet", lambda t, pa: column(t, pa, "scenario", ["latency-1s"] + t["scenario"].to_pylist()[1:]))
    elif case == "markdown in a label":
        _damage(folder, "suite-tests.parquet", lambda t, pa: column(t, pa, "label", ["a|b\n# hi"] * t.num_rows))
    elif case == "no learned tests":
        _damage(folder, "suite-tests.parquet", lambda t, pa: column(t, pa, "kind", ["controller"] * t.num_rows))
    elif case == "a selection seed":
        _damage(folder, "suite-tests.parquet", lambda t, pa: column(t, pa, "seed", [2] * t.num_rows))
    elif case == "negative indicator":
        _damage(folder, "validation-tests.parquet", lambda t, pa: column(t, pa, "J_xy", [-1.0] * t.num_rows))
    elif case == "a test twice":
        _damage(folder, "suite-tests.parquet", lambda t, pa: pa.concat_tables([t, t.slice(0, 1)]))
    elif case == "huge seeds":
        for name in ("suite-tests.parquet", "validation-tests.parquet"):  # seeds far apart: reported as they are, nothing built from their range
            _damage(folder, name, lambda t, pa: column(t, pa, "seed", [{10: 4, 11: 2**62}.get(s, s) for s in t["seed"].to_pylist()]))
    else:
        manifest = json.loads((folder / "tables" / "manifest.json").read_text())
        change = {"commands": ["```\n# injected"]} if case == "manifest command" else {"controller": ["aicardi"]}
        (folder / "tables" / "manifest.json").write_text(json.dumps(manifest | change))
    out = runner.invoke(app, ["report", "--from", str(folder)])
    if case == "huge seeds":
        assert out.exit_code == 0 and "Training seeds 4, 4611686018427387904 (2 per input and engine)" in (folder / "report.md").read_text(), out.output
        return
    assert out.exit_code == 4 and len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.output, out.output
    assert not (folder / "report.md").exists() and not (folder / "report.json").exists()


def test_a_held_out_report_refuses_the_seeds_and_starts_the_recipe_was_chosen_on(held_run, tmp_path):
    store, result, _ = held_run  # seed 0
    out = runner.invoke(app, ["eval", result.run_id, "--store", str(store.root), "--suite", "robustness", "--scenario", "nominal", "--tests", "4", "--suite-seed", "98"])
    assert out.exit_code == 0, out.output
    chosen = runner.invoke(app, ["report", "--held-out", "--suite-seed", "98", "--store", str(store.root), "--out", str(tmp_path / "x")])
    assert chosen.exit_code == 2 and "training seed 0, one of the seeds 0–3 the recipes were chosen on" in chosen.stderr, chosen.output
    same_seed = runner.invoke(app, ["report", "--held-out", "--suite-seed", "20261216", "--store", str(store.root), "--out", str(tmp_path / "x")])
    assert same_seed.exit_code == 2 and "the seed the recipes were chosen on" in same_seed.stderr
    assert not (tmp_path / "x" / "tables").exists()


def test_the_recipe_report_shows_the_suite_beside_the_controller(held_run, tmp_path):
    store, result, _ = held_run
    assert runner.invoke(app, ["eval", result.run_id, "--store", str(store.root), "--suite", "robustness", "--tests", "15"]).exit_code == 0
    out = runner.invoke(app, ["report", "--recipes", "--store", str(store.root), "--out", str(tmp_path / "r"), "--json"])
    assert out.exit_code == 0, out.output
    section = next(s for s in json.loads(out.stdout)["robustness"] if s["suite"] == "robustness")
    assert section["runs"] == 1 and section["tests_per_scenario"] == 15 and len(section["rows"]) == 11
    nominal = section["rows"][0]
    assert nominal["controller"]["success_rate"] == 1.0 and nominal["controller"]["tests"] == 15  # the controller parks from every start
    assert nominal["learned"]["tests"] == 15 and len(nominal["seed_success"]) == 1
    text = (tmp_path / "r" / "recipes.md").read_text()
    assert "## Robustness" in text and "| latency-100ms |" in text and "controller success" in text


def test_a_large_suite_goes_through_in_chunks_of_runs_with_the_same_numbers(held_run, monkeypatch):
    """Runs beyond one batch's memory are stepped a few at a time; every draw is keyed per test,
    so each run's tests do not depend on which runs shared its batch."""
    import ddrive.runs.suite_runs as run_suites

    store, result, config = held_run
    other = train(TrainConfig(steps=300, delta=1.0, seed=1, **recipe_fields("paper+repeat")), store, TrainOptions(checkpoint_every=300))
    folders = [result.path, other.path]
    names = ["obs-noise-1cm-1deg", "latency-50ms"]
    together = run_suites.evaluate_suite(folders, store, "robustness", 12, names)
    batches = []
    monkeypatch.setattr(run_suites, "MAX_BATCH_TESTS", 12)
    import ddrive.learn.policy as policy_module

    original = policy_module.ActorPolicy

    class CountingPolicy(original):  # type: ignore[misc, valid-type]
        def __init__(self, configs, arrays):
            batches.append(len(arrays))
            super().__init__(configs, arrays)

    monkeypatch.setattr(policy_module, "ActorPolicy", CountingPolicy)
    apart = run_suites.evaluate_suite(folders, store, "robustness", 12, names)
    assert batches == [1, 1]
    assert [s["per_run"] for s in apart.scenarios] == [s["per_run"] for s in together.scenarios]
    assert together.scenarios[0]["per_run"][0] != together.scenarios[0]["per_run"][1]  # two different runs
