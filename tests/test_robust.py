"""Training for a real robot: randomised latency, mismatch, starts and observations; last-action
inputs and their exports; robot presets; ``--recipe recommended``."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from native_support import ENGINES
from population_support import whole_and_resumed
from typer.testing import CliRunner

from ddrive.cli import app
from ddrive.errors import ConfigError
from ddrive.learn.config import TrainConfig
from ddrive.learn.policy import ActorPolicy
from ddrive.learn.recipes import RECOMMENDED, RECOMMENDED_COST, canonical_name, recipe_cost, recipe_fields
from ddrive.learn.trainer import PopulationTrainer
from ddrive.sim.domain import DomainSpec
from ddrive.sim.env import BatchedDiffDrive, RobotSpec
from ddrive.sim.model import DEFAULT_PARAMS, TURTLEBOT3_BURGER, body_to_wheels, euler_step, wheels_to_body

runner = CliRunner()
ROBUST = "parking+relnoise+td3+obsnoise+delay+lastact+mismatch+farstart"


# --- the configuration ---------------------------------------------------------------------------


def test_the_paper_run_ids_are_unchanged_and_the_new_fields_are_checked():
    assert TrainConfig().run_id == "U-c8-gaussian-d0.8-s0-4c15deee"
    assert not TrainConfig().randomised and TrainConfig(**recipe_fields(ROBUST)).randomised
    for fields, message in (
        ({"latency_min": 0.05, "latency_max": 0.01}, "must not exceed latency_max"),
        ({"wheel_radius_spread": 1.0}, "below 1"),
        ({"spawn_radius_max": 2.0}, "together"),
        ({"spawn_radius_min": 0.5, "spawn_radius_max": 2.6}, "inside the world"),
        ({"last_actions": -1}, "last_actions must be an integer >= 0"),
        ({"obs_noise_xy": -0.1}, "obs_noise_xy must be a finite number >= 0"),
        ({"robot_preset": "roomba"}, "unknown robot 'roomba'"),
    ):
        with pytest.raises(ConfigError, match=message):
            TrainConfig(**fields)


def test_the_turtlebot_preset_moves_like_a_turtlebot():
    config = TrainConfig(robot_preset="turtlebot3-burger")
    assert config.robot == TURTLEBOT3_BURGER and config.run_id.startswith("turtlebot3_burger-U-c8-")
    assert TrainConfig.from_dict(config.to_dict()) == config
    full = TURTLEBOT3_BURGER.wheel_speed_max
    assert wheels_to_body(np.array([full, full]), TURTLEBOT3_BURGER)[1] == pytest.approx(0.22)  # its top speed
    assert wheels_to_body(np.array([full, -full]), TURTLEBOT3_BURGER)[0] == pytest.approx(2 * 0.033 * full / 0.160)  # r·(ω_R − ω_L)/separation
    with pytest.raises(ConfigError, match="differ from the turtlebot3-burger preset"):
        TrainConfig(robot_preset="turtlebot3-burger", robot=DEFAULT_PARAMS.__class__(wheel_radius=0.05))


def test_recommended_names_a_recipe_and_its_cost():
    assert canonical_name("recommended") == canonical_name(RECOMMENDED) and recipe_cost("recommended") == RECOMMENDED_COST
    assert recipe_cost("parking") is None
    assert recipe_fields("recommended")["recipe"] == canonical_name(RECOMMENDED)


# --- the randomised robot ----------------------------------------------------------------------------


def _env(domain: DomainSpec, specs=None, seeds=(0,)) -> BatchedDiffDrive:
    specs = specs or [RobotSpec("U", "c1", 1.0, "paper")] * len(seeds)
    return BatchedDiffDrive(specs, list(seeds), DEFAULT_PARAMS, [domain] * len(specs))


@pytest.mark.parametrize("delay", [0, 3, 10, 14, 20])
def test_a_latency_delays_each_command_by_its_steps(delay):
    """Against a plain queue of ΔT steps (the suite's definition): the command of period k drives
    the robot from step k·R + d on; before the first one arrives the robot stands still."""
    env = _env(DomainSpec(latency_steps=(delay, delay)))
    start = np.array([[0.3, -0.5, 0.2]])
    env.reset(start)
    repeat, periods = 10, 6
    commands = [np.array([[0.4 * (-1) ** k + 0.1 * k, 0.5 + 0.05 * k]]) for k in range(periods)]
    for command in commands:
        out = env.step_held(command, np.array([repeat]))
    q = start.copy()
    for step in range(periods * repeat):
        k = (step - delay) // repeat
        q = euler_step(q, commands[k] if k >= 0 else np.zeros((1, 2)), DEFAULT_PARAMS.dt)
    assert out.final_state == pytest.approx(q, abs=1e-12)
    assert (env.domain is None) == (delay == 0) and (env.domain is None or env.domain.delay[0] == delay)


def test_a_wheel_mismatch_runs_commands_through_the_true_wheels():
    specs = [RobotSpec("U", "c1", 1.0, "paper"), RobotSpec("Omega", "c1", 1.0, "paper")]
    env = _env(DomainSpec(wheel_radius_spread=0.2, half_track_spread=0.2), specs, seeds=(3, 4))
    r, b = env.domain.wheel_radius.copy(), env.domain.half_track.copy()
    assert np.all(np.abs(r / DEFAULT_PARAMS.wheel_radius - 1) <= 0.2) and not np.allclose(r, DEFAULT_PARAMS.wheel_radius)
    env.reset(np.zeros((2, 3)))
    commands = np.array([[0.7, 0.4], [12.0, 9.0]])
    out = env.step_held(commands, np.array([1, 1]))
    true_u = []
    for i in range(2):
        true = DEFAULT_PARAMS.__class__(wheel_radius=float(r[i]), half_track=float(b[i]))
        wheels = body_to_wheels(commands[i], DEFAULT_PARAMS) if i == 0 else commands[i]
        true_u.append(wheels_to_body(wheels, true))
    assert out.omega_v == pytest.approx(np.array(true_u), rel=1e-12)


@pytest.mark.parametrize("spawn", ["circle", "disk"])
def test_start_radii_cover_their_range(spawn):
    specs = [RobotSpec("U", "c8", 1.0, "bounded", spawn)] * 400
    env = _env(DomainSpec(spawn_radius=(0.5, 2.0)), specs, seeds=range(400))
    d = np.hypot(env.state[:, 1], env.state[:, 2])
    if spawn == "circle":
        assert d.min() >= 0.5 - 1e-12 and d.max() <= 2.0 + 1e-12 and d.min() < 0.6 and d.max() > 1.9
    else:
        assert d.max() <= 2.0 + 1e-12 and np.mean(d < 1.0) == pytest.approx(0.25, abs=0.06)  # uniform over the disc of radius 2


def test_an_episode_draws_what_it_would_draw_alone():
    domain = DomainSpec(latency_steps=(0, 20), wheel_radius_spread=0.05, half_track_spread=0.05, spawn_radius=(0.5, 2.0))
    alone = _env(domain, [RobotSpec("U", "c8", 1.0)], seeds=(7,))
    crowd = _env(domain, [RobotSpec("Omega", "c3", 0.8)] * 2 + [RobotSpec("U", "c8", 1.0)], seeds=(1, 2, 7))
    assert alone.domain.delay[0] == crowd.domain.delay[2] and alone.domain.wheel_radius[0] == crowd.domain.wheel_radius[2]
    assert np.array_equal(alone.state[0], crowd.state[2])


@pytest.mark.parametrize("engine", ENGINES)
def test_a_randomised_population_resumes_and_a_member_learns_what_it_learns_alone(engine):
    configs = [TrainConfig(**recipe_fields(ROBUST), input_type=i, seed=s, steps=700, engine=engine) for i, s in (("U", 0), ("Omega", 1))]
    whole, resumed = whole_and_resumed(configs, 350)
    for name in ("actor", "critic", "critic_target"):
        assert torch.equal(getattr(whole.nets, name), getattr(resumed.nets, name)), name
    alone = PopulationTrainer(configs[1:])
    alone.run()
    assert torch.equal(alone.nets.actor[0], whole.nets.actor[1])
    assert whole.replay.obs_dim == 7 and whole.feature_dim == 7


def test_the_observation_carries_noise_and_the_last_actions():
    configs = [TrainConfig(**recipe_fields(ROBUST), seed=s, steps=2000) for s in range(2)]
    trainer = PopulationTrainer(configs)
    trainer.run(1500)
    rows = trainer.replay.data[:, : trainer.replay.size].numpy()
    obs, action, next_obs = rows[..., :7], rows[..., 7:9], rows[..., 10:17]
    limits = DEFAULT_PARAMS.action_limits("U")
    # The next observation's newest last action is the action of the transition, over its limit …
    assert np.allclose(next_obs[..., 3:5], action / limits, atol=1e-6)
    # … and it moves one place back in the observation after.
    continuing = np.all(next_obs[:, :-1, 3:5] == obs[:, 1:, 3:5], axis=-1)
    assert continuing.mean() > 0.9  # (not where an episode restarted)
    restarted = np.all(obs[..., 3:7] == 0, axis=-1)
    assert 0 < restarted.mean() < 0.1


def test_an_actor_with_last_actions_remembers_its_own_until_reset():
    config = TrainConfig(last_actions=2)
    trainer = PopulationTrainer([config])
    policy = ActorPolicy(config, trainer.actor_arrays(0))
    states = np.array([[0.2, 0.5, -0.4], [1.0, -0.3, 0.1]])
    first = policy(states)
    second = policy(states)
    scale = DEFAULT_PARAMS.action_limits("U")
    expected = policy.observe(np.column_stack([states, first / scale, np.zeros((2, 2))]))
    assert np.array_equal(second, expected)
    assert np.array_equal(policy.observe_physical(np.column_stack([states, first, np.zeros((2, 2))])), expected)
    policy.reset()
    assert np.array_equal(policy(states), first)


# --- exports and the command line --------------------------------------------------------------------


def test_an_actor_with_last_actions_exports_with_its_inputs_stated(tmp_path):
    pytest.importorskip("onnxruntime")
    result = runner.invoke(app, ["train", "--recipe", "paper+lastact+delay", "--steps", "400", "--store", str(tmp_path), "--json"])
    assert result.exit_code == 0, result.output
    assert runner.invoke(app, ["eval", "latest", "--store", str(tmp_path)]).exit_code == 0
    exported = runner.invoke(app, ["export", "latest", "--store", str(tmp_path), "--format", "all", "--json"])
    assert exported.exit_code == 0, exported.output
    manifest = json.loads(exported.stdout)
    folder = tmp_path / "exports" / json.loads(result.stdout)["run_id"]
    import onnx

    model = onnx.load(str(folder / "actor.onnx"))
    assert model.graph.input[0].name == "observation" and model.graph.input[0].type.tensor_type.shape.dim[1].dim_value == 7
    meta = {p.key: p.value for p in model.metadata_props}
    assert meta["last_actions"] == "2" and json.loads(meta["input_layout"])[3] == "last action 1: omega (rad/s)"
    assert "then the actions this model returned at its last 2 calls, newest first" in model.doc_string
    header = (folder / "c" / "ddrive_actor.h").read_text()
    assert "#define DDRIVE_INPUT_DIM 7" in header and "const float input[DDRIVE_INPUT_DIM]" in header
    written = json.loads((folder / "export.json").read_text())
    assert written["matches_ddrive_eval"] is True  # the verifier's torch loop, with its own last actions, is the validation
    assert written["states_checked"] > 70_000 and all(check["passed"] for check in written["checks"].values())
    assert manifest["run_id"] == written["run_id"]


def test_train_recommended_uses_its_cost_and_states_its_expansion(tmp_path):
    result = runner.invoke(app, ["train", "--recipe", "recommended", "--steps", "300", "--store", str(tmp_path), "--json", "--engine", "torch"])
    assert result.exit_code == 0, result.output
    run_id = json.loads(result.stdout)["run_id"]
    record = json.loads((tmp_path / "runs" / run_id / "run.json").read_text())
    assert record["config"]["cost"] == RECOMMENDED_COST and record["config"]["recipe"] == canonical_name(RECOMMENDED)
    other = runner.invoke(app, ["train", "--recipe", "recommended", "--cost", "c3", "--steps", "300", "--store", str(tmp_path), "--json"])
    assert json.loads((tmp_path / "runs" / json.loads(other.stdout)["run_id"] / "run.json").read_text())["config"]["cost"] == "c3"
    assert "recommended (= " in runner.invoke(app, ["train", "--help"]).output.replace("\n", " ")


def test_a_controller_drives_the_turtlebot_when_asked(tmp_path):
    result = runner.invoke(app, ["eval", "--controller", "aicardi", "--robot", "turtlebot3-burger", "--delta", "1.0", "--store", str(tmp_path), "--json"])
    assert result.exit_code == 0, result.output
    document = json.loads(result.stdout)
    assert "turtlebot3_burger" in document["run_id"]
    actions = np.array([t for t in document["tests"]])
    assert len(actions) == 10
    record = json.loads((tmp_path / "controllers" / document["run_id"] / "controller.json").read_text())
    assert record["robot"] == "turtlebot3-burger"
    assert math.isfinite(document["means"]["mean_J_xy"])
