"""Recipes and their switches: parsing, config identity, held actions, the noise floor, reward scaling."""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import pytest

from ddrive.errors import ConfigError
from ddrive.learn.config import PAPER_DEFAULTS, TrainConfig
from ddrive.learn.noise import BatchedNoise, annealed_sigma
from ddrive.learn.recipes import canonical_name, recipe_fields, recipe_switches
from ddrive.sim.env import BatchedDiffDrive, RobotSpec
from ddrive.sim.model import DEFAULT_PARAMS, euler_step
from ddrive.sim.rollout import held_policy
from ddrive.sweep.grid import SweepSpec


def test_recipe_names_are_canonical_and_bad_ones_refused():
    assert canonical_name("paper") == "paper" and recipe_fields("paper") == {"recipe": "paper"}
    assert canonical_name("paper+floor+repeat") == canonical_name("paper+repeat+floor") == "paper+floor+repeat"
    assert canonical_name("paper+scale+repeat+anneal+floor") == "parking"
    assert canonical_name("paper+floor+relnoise+anneal+repeat+scale") == canonical_name("relnoise+parking") == "parking+relnoise"
    assert recipe_fields("parking") == {"noise_floor": 0.2, "noise_anneal_steps": 8_000, "action_repeat": 10, "reward_scale": 0.1, "recipe": "parking"}
    assert recipe_fields("paper+repeat") == {"action_repeat": 10, "recipe": "paper+repeat"}
    with pytest.raises(ConfigError, match="unknown recipe part 'td9'"):
        recipe_switches("paper+td9")
    with pytest.raises(ConfigError, match="noise_floor"):
        TrainConfig(noise_floor=1.5)
    with pytest.raises(ConfigError, match="action_repeat"):
        TrainConfig(action_repeat=0)


def test_paper_runs_keep_the_ids_they_had_before_recipes_existed():
    config = TrainConfig(cost="c3", seed=2)
    old_fields = {k: v for k, v in config.to_dict().items() if k not in PAPER_DEFAULTS}
    old_hash = hashlib.sha256(json.dumps(old_fields, sort_keys=True, separators=(",", ":")).encode()).hexdigest()
    assert config.config_hash() == old_hash and config.run_id.endswith(old_hash[:8])
    other = TrainConfig(cost="c3", seed=2, **recipe_fields("paper+floor"))
    assert other.config_hash() != old_hash and other.run_id.startswith("paper_floor-U-c3")


def test_sweep_recipes_are_an_axis():
    spec = SweepSpec(inputs=("U",), costs=("c1",), noises=("gaussian",), deltas=(1.0,), seeds=2, recipes=("paper", "paper+batch"))
    configs = spec.configs()
    assert [(c.recipe, c.batch_size, c.seed) for c in configs] == [("paper", 32, 0), ("paper", 32, 1), ("paper+batch", 128, 0), ("paper+batch", 128, 1)]
    assert "recipes" not in SweepSpec().to_dict()  # the paper sweep keeps its id


def test_noise_floor_stops_the_annealing():
    sigma, anneal = np.array([1.0, 0.5]), np.array([800.0, 800.0])
    assert annealed_sigma(sigma, anneal, 400, np.array([0.2, 0.2])).tolist() == [0.5, 0.25]
    assert annealed_sigma(sigma, anneal, 780, np.array([0.2, 0.0])).tolist() == pytest.approx([0.2, 0.5 * 20 / 800])
    assert annealed_sigma(sigma, anneal, 10_000, np.array([0.2, 0.0])).tolist() == [0.2, 0.0]


def test_relative_noise_scales_sigma_by_each_action_limit():
    config = TrainConfig(input_type="Omega", **recipe_fields("paper+relnoise"))
    wheel = 1.0 / DEFAULT_PARAMS.wheel_radius  # the bounded wheel-speed limit, 38.46 rad/s
    assert config.noise_params.sigma == 0.3 and config.noise_params.scale == pytest.approx((wheel, wheel))
    assert TrainConfig(input_type="U", noise_relative=True, noise_sigma=0.5).noise_params.scale == (math.pi, 1.0)
    assert TrainConfig(input_type="Omega").noise_params.scale == (1.0, 1.0)  # the paper: 1 rad/s per wheel
    members = [TrainConfig(input_type="U", noise_relative=True, noise_sigma=0.3, noise_floor=0.2, seed=s) for s in range(4000)]
    noise = BatchedNoise([c.noise_params for c in members], [c.seed for c in members])
    std_start, std_late = noise.sample(0).std(axis=0), noise.sample(5000).std(axis=0)
    np.testing.assert_allclose(std_start, [0.3 * math.pi, 0.3], rtol=0.05)
    np.testing.assert_allclose(std_late, [0.2 * 0.3 * math.pi, 0.2 * 0.3], rtol=0.05)  # annealed to its floor
    with pytest.raises(ConfigError, match="noise_relative"):
        TrainConfig(noise_relative="yes")


def test_a_held_action_is_that_many_euler_steps_and_the_rewards_add_up():
    specs = [RobotSpec("U", "c1", 1.0), RobotSpec("U", "c1", 1.0), RobotSpec("Omega", "c2", 0.8)]
    held, single = BatchedDiffDrive(specs, [1, 2, 3]), BatchedDiffDrive(specs, [1, 2, 3])
    start = np.array([[0.3, 0.5, -0.2], [0.0, 2.493, 0.0], [-2.0, 0.1, 0.4]])
    held.reset(start)
    single.reset(start)
    actions = np.array([[0.4, 0.3], [0.0, 1.0], [5.0, -3.0]])  # robot 1 drives out of the world (|x| < 2.5) within the period
    repeat = np.array([4, 4, 1])
    out = held.step_held(actions, repeat)
    total, state, ended = np.zeros(3), start.copy(), np.zeros(3, bool)
    for k in range(4):
        step = single.step(np.where((~ended & (k < repeat))[:, None], actions, 0.0))
        live = ~ended & (k < repeat)
        total[live] += step.reward[live]
        state[live] = step.final_state[live]
        ended |= live & (step.terminated | step.truncated)
    expected0 = start[0]
    for _ in range(4):
        expected0 = euler_step(expected0, actions[0], DEFAULT_PARAMS.dt)
    np.testing.assert_allclose(out.final_state[0], expected0, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(out.reward, total)
    assert out.terminated.tolist() == [False, True, False]
    assert out.episode_step.tolist() == [4, int(out.episode_step[1]), 1] and 1 <= out.episode_step[1] < 4
    assert held.episode_step.tolist() == [4, 0, 1]  # the robots that waited kept their clocks
    np.testing.assert_array_equal(out.state[2], out.final_state[2])  # the Ω robot (period 1) waited in place


def test_a_robot_that_waits_out_a_period_keeps_its_clock_and_restarts_once():
    # robot 0 (period 1) reaches the time limit in the period's first step, robot 1 (period 3)
    # in its second sub-step; both restart once and then wait, clocks at 0, while robot 2 drives on
    specs = [RobotSpec("U", "c1", 1.0)] * 3
    held, alone = BatchedDiffDrive(specs, [4, 5, 6]), BatchedDiffDrive(specs[:1], [5])
    start = np.array([[0.1, 0.5, 0.5], [0.2, -0.5, 0.3], [0.0, 1.0, -1.0]])
    limit = DEFAULT_PARAMS.max_episode_steps
    held.set_state(start, np.array([5, 7, 2]), np.array([limit - 1, limit - 2, 10]))
    alone.set_state(start[1:2], np.array([7]), np.array([limit - 2]))
    actions = np.full((3, 2), 0.1)
    out = held.step_held(actions, np.array([1, 3, 3]))
    first, second = alone.step(actions[1:2]), alone.step(actions[1:2])
    assert out.truncated.tolist() == [True, True, False] and not out.terminated.any()
    assert out.episode_step.tolist() == [limit, limit, 13]
    assert held.episode_index.tolist() == [6, 8, 2] and held.episode_step.tolist() == [0, 0, 13]
    np.testing.assert_array_equal(held.state[:2], held.start_states(np.array([0, 1]), np.array([6, 8])))
    assert out.reward[1] == first.reward[0] + second.reward[0]
    np.testing.assert_array_equal(out.final_state[1], second.final_state[0])


def test_held_policy_asks_every_k_calls():
    calls = []

    def policy(states):
        calls.append(states.copy())
        return states[:, :2] * 0 + len(calls)

    act = held_policy(policy, 3)
    outputs = [act(np.full((2, 3), float(i)))[0, 0] for i in range(7)]
    assert outputs == [1, 1, 1, 2, 2, 2, 3] and [c[0, 0] for c in calls] == [0.0, 3.0, 6.0]
    assert held_policy(policy, 1) is policy


def test_a_run_with_held_actions_validates_and_exports_with_the_same_period(tmp_path):
    from ddrive.export.exporter import export_run
    from ddrive.pipeline import TrainOptions, evaluate_run, train
    from ddrive.store import mcap_log
    from ddrive.store.files import Store
    from ddrive.store.record import RunRecord

    store = Store(tmp_path / "store")
    config = TrainConfig(steps=300, cost="c3", **recipe_fields("paper+repeat+floor"))
    result = train(config, store, TrainOptions(checkpoint_every=150, log_every=1))
    evaluate_run(result.run_id, store, 2)
    record = RunRecord.read(result.path)
    changes = set()
    previous = {}
    for _, _, _, m in mcap_log.read_messages(record.verified_bytes(result.path, "eval/tests.mcap"), topics=["/ddrive/step"]):
        if m["action"] is not None and previous.get(m["test"]) is not None and m["action"] != previous[m["test"]]:
            changes.add(m["k"] % 10)
        previous[m["test"]] = m["action"]
    assert changes <= {0}  # the action changes only at the start of a 10-step control period
    exported = export_run(result.run_id, store, ["onnx"], tmp_path / "export")
    loop = exported.checks["onnx"].closed_loop  # onnxruntime, holding actions the same way, agrees
    assert exported.checks["onnx"].passed and loop["tests"] == 2 and not loop["outcome_differences"]


def test_sincos_features_are_continuous_where_theta_wraps():
    import torch

    from ddrive.learn.policy import features

    states = torch.tensor([[math.pi / 2, 0.3, -0.4], [math.pi, 1.0, 2.0], [-math.pi, 1.0, 2.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    out = features(states, "sincos")
    np.testing.assert_allclose(out[0].numpy(), [1.0, 0.0, 0.3, -0.4], atol=1e-15)
    np.testing.assert_allclose(out[1].numpy(), out[2].numpy(), atol=1e-15)  # θ = π and θ = −π are one pose
    np.testing.assert_array_equal(out[3].numpy(), [0.0, 1.0, 0.0, 0.0])
    assert features(states, "raw") is states
    assert TrainConfig(observation="sincos").population_key() != TrainConfig().population_key()
    with pytest.raises(ConfigError, match="unknown observation 'polar'"):
        TrainConfig(observation="polar")


def test_a_sincos_run_trains_and_exports_in_every_format_taking_the_raw_state(tmp_path):
    from ddrive.export.actor import DeployableActor, allowance_used, allowed_error, reference_float64
    from ddrive.export.exporter import export_run
    from ddrive.export.onnx_format import OnnxPolicy
    from ddrive.learn.policy import ActorPolicy
    from ddrive.pipeline import TrainOptions, evaluate_run, load_actor, train
    from ddrive.store.files import Store, read_run_json
    from ddrive.store.record import RunRecord

    store = Store(tmp_path / "store")
    config = TrainConfig(input_type="Omega", steps=400, cost="c1", **recipe_fields("paper+sincos"))
    result = train(config, store, TrainOptions(checkpoint_every=400, log_every=1))
    assert read_run_json(result.path)["config"]["observation"] == "sincos"
    from ddrive.evaluate.indicators import validate

    stored = evaluate_run(result.run_id, store, 2).means
    direct = validate(ActorPolicy(config, load_actor(result.path, RunRecord.read(result.path))), config.robot_spec, 2).means()
    assert stored == direct  # the store validates the sincos actor exactly as the actor validates itself
    exported = export_run(result.run_id, store, ["onnx", "torchscript", "c"], tmp_path / "export")
    assert set(exported.checks) == {"onnx", "torchscript", "c"} and all(check.passed for check in exported.checks.values())
    onnx = OnnxPolicy((tmp_path / "export" / "actor.onnx").read_bytes())
    states = np.array([[math.pi, 0.4, -0.2], [-math.pi, 0.4, -0.2], [0.5, -1.0, 0.3]])
    arrays = load_actor(result.path, RunRecord.read(result.path))
    actor = DeployableActor.from_arrays(result.run_id, config, arrays)
    exact = reference_float64(actor, states)  # the float32 weights in float64; any float32 evaluation is within the proven bound
    assert allowance_used(onnx(states), exact, allowed_error(actor, states, exact)) <= 1
    assert allowance_used(ActorPolicy(config, arrays)(states), exact, allowed_error(actor, states, exact)) <= 1
    np.testing.assert_allclose(onnx(states[:1]), onnx(states[1:2]), rtol=1e-5, atol=1e-5)  # continuous through ±π


def test_recipe_report_groups_runs_by_recipe_and_averages_their_seeds(tmp_path):
    from ddrive.pipeline import TrainOptions, evaluate_run, train
    from ddrive.report.recipe_study import build_recipe_report
    from ddrive.store.files import Store, read_run_json

    store = Store(tmp_path / "store")
    evals = {}
    for recipe in ("paper", "paper+floor"):
        for seed in (0, 1):
            result = train(TrainConfig(steps=900, cost="c2", seed=seed, **recipe_fields(recipe)), store, TrainOptions(checkpoint_every=900, log_every=1))
            evaluate_run(result.run_id, store, 2)
            evals.setdefault(recipe, []).append(read_run_json(result.path)["eval"])
    summary = build_recipe_report(store, tmp_path / "out")
    rows = {r["recipe"]: r for r in summary["rows"]}
    assert sorted(rows) == ["paper", "paper+floor"]
    for recipe, runs in evals.items():
        assert rows[recipe]["seeds"] == 2 and rows[recipe]["tests"] == 4
        assert rows[recipe]["mean_J_xy"] == pytest.approx(np.mean([e["mean_J_xy"] for e in runs]), rel=1e-12)
        assert rows[recipe]["success_rate"] == pytest.approx(np.mean([e["success_rate"] for e in runs]))
    assert {r["input_type"] for r in summary["references"]} == {"U"} and summary["references"][0]["success_rate"] == 1.0
    text = (tmp_path / "out" / "recipes.md").read_text()
    assert "| paper+floor | U | c2 |" in text and all((tmp_path / "out" / f).stat().st_size > 1000 for f in ("recipes-learning.png", "recipes-best-U.png"))


def test_td3_members_learn_alone_what_they_learn_together_and_resume_exactly():
    import torch

    from ddrive.learn.trainer import PopulationTrainer

    td3 = recipe_fields("paper+td3")
    member = TrainConfig(input_type="Omega", cost="c3", seed=2, steps=300, **td3)
    others = [TrainConfig(input_type="U", cost="c8", seed=5, steps=300, **(td3 | {"target_noise": 0.4})), TrainConfig(cost="c1", seed=7, steps=300, **td3)]
    alone, together = PopulationTrainer([member]), PopulationTrainer([others[0], member, others[1]])
    alone.run()
    together.run()
    assert together.nets.critic.shape[0] == 6  # two critics per member
    assert torch.equal(alone.nets.actor[0], together.nets.actor[1])
    assert torch.equal(alone.nets.critic[[0, 1]], together.nets.critic[[1, 4]])  # member 1's critics are rows 1 and P + 1
    first_half = PopulationTrainer([member])
    first_half.run(180)
    resumed = PopulationTrainer([member])
    resumed.load_member_states(list(first_half.member_states()))
    resumed.run()
    for name in ("actor", "critic", "actor_target", "critic_target"):
        assert torch.equal(getattr(resumed.nets, name), getattr(alone.nets, name)), name


def test_the_recipe_report_groups_older_spellings_with_their_recipe_and_keeps_budgets_apart():
    from ddrive.report.recipe_study import curve_rows, group_key, recipe_label
    from ddrive.store.record import RunRecord

    def run(recipe, steps, seed=0, **more):
        config = {"recipe": recipe, "input_type": "U", "cost": "c8", "noise": "gaussian", "delta": 1.0, "steps": steps, "seed": seed, **more}
        return RunRecord(f"{recipe}-{steps}-{seed}", "0" * 64, config, {})

    assert group_key(run("paper+floor+anneal+repeat+scale", 160_000)) == group_key(run("parking", 160_000))
    assert group_key(run("parking", 160_000, engine="torch")) == group_key(run("parking", 160_000))
    assert group_key(run("parking", 160_000, engine="native"))[0] == "parking@native"
    assert group_key(run("paper+floor+relnoise+anneal+repeat+scale+td3", 1))[0] == "parking+relnoise+td3"
    assert group_key(run("parking", 160_000)) != group_key(run("parking", 320_000))
    burger = run("parking", 1, engine="native", robot_preset="turtlebot3-burger")
    assert recipe_label(burger) == "parking@native [turtlebot3-burger]" and recipe_label(burger, robot=False) == "parking@native"
    rows = [{"input_type": "U", "recipe": f"r{i}", "success_rate": i / 10} for i in range(9)] + [{"input_type": "U", "recipe": "paper", "success_rate": 0.0}]
    assert [r["recipe"] for r in curve_rows(rows, "U")] == ["r8", "r7", "r6", "r5", "r4", "r3", "paper"]
