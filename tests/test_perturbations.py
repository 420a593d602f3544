"""One perturbation module for training and the suites: the same values build the same objects,
and one robot driven through the training environment and through a suite scenario with the
same perturbations follows the same trajectory, bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ddrive import rng
from ddrive.errors import ConfigError
from ddrive.evaluate.controllers import AicardiController
from ddrive.evaluate.indicators import validate_starts
from ddrive.evaluate.suites import ObservedPolicy, Scenario, run_scenario
from ddrive.learn.config import TrainConfig
from ddrive.learn.observer import Observer
from ddrive.sim.domain import DomainSpec
from ddrive.sim.env import BatchedDiffDrive, RobotSpec
from ddrive.sim.model import DEFAULT_PARAMS, TURTLEBOT3_BURGER, InputType
from ddrive.sim.perturbations import (
    OBS_NOISE_STREAM,
    CommandDelay,
    Latency,
    ModelMismatch,
    ObservationNoise,
    Perturbations,
    StartDistribution,
    perturbations_of,
)
from ddrive.sim.rollout import held_policy

NOISE = {"obs_noise_xy": 0.01, "obs_noise_theta": math.radians(1.0)}


# --- the same values, the same objects -------------------------------------------------------------


def test_a_training_switch_and_a_scenario_of_the_same_values_build_the_same_objects():
    config = TrainConfig(latency_min=0.05, latency_max=0.05, spawn_radius_min=1.5, spawn_radius_max=1.5, **NOISE)
    scenario = Scenario("probe", radius=1.5, latency=0.05, **NOISE)
    trained, suite = perturbations_of(config), scenario.perturbations(config.robot)
    assert trained.latency == suite.latency == Latency(10, 10) == Latency.of_seconds(0.05, 0.05, DEFAULT_PARAMS.dt)
    assert trained.noise == suite.noise == ObservationNoise(0.01, math.radians(1.0))
    assert trained.starts == suite.starts == StartDistribution("circle", 1.5, 1.5)
    # the trainer's DomainSpec (steps of ΔT) is the same robot as the switches it was made from
    spec = DomainSpec(config.latency_steps, config.wheel_radius_spread, config.half_track_spread, (1.5, 1.5)).perturbations()
    assert (spec.latency, spec.mismatch) == (trained.latency, trained.mismatch)
    # a mismatch is one object whether its factor is fixed (a suite's) or drawn per episode (training's)
    assert Scenario("m", wheel_radius_scale=1.05).perturbations().mismatch == ModelMismatch(1.05)
    assert perturbations_of(TrainConfig(wheel_radius_spread=0.05)).mismatch == ModelMismatch(wheel_radius_spread=0.05)
    assert Scenario("d", starts="disk").perturbations().starts == StartDistribution("disk", 0.3, 1.0)  # a disc has no inner radius
    assert not Perturbations().simulated and not Scenario("nominal").perturbations().steps_differ


def test_bad_perturbations_are_refused_with_their_values():
    for make, message in (
        (lambda: Latency(3, 2), r"0 <= low <= high, got \(3, 2\)"),
        (lambda: ModelMismatch(wheel_radius_spread=1.0), "below 1"),
        (lambda: ModelMismatch(half_track_scale=0.0), "half_track_scale must be a finite number > 0"),
        (lambda: ObservationNoise(sigma_xy=-0.1), "sigma_xy must be a finite number >= 0"),
        (lambda: StartDistribution("spiral"), "unknown start kind 'spiral'"),
        (lambda: ModelMismatch(wheel_radius_spread=0.1).true_params(DEFAULT_PARAMS), "not one true robot"),
    ):
        with pytest.raises(ConfigError, match=message):
            make()
    with pytest.raises(ConfigError, match="grid starts are a suite's fixed set"):
        BatchedDiffDrive([RobotSpec()], [0], DEFAULT_PARAMS, [Perturbations(starts=StartDistribution("grid"))])


# --- one robot, both paths ---------------------------------------------------------------------------


def _train_path(spec, scenario, params, start, repeat, observe):
    """The trainer's loop (``PopulationTrainer.train_step``) for one robot: observe, act, hold the
    action a control period on the training environment; the states at each period's end."""
    env = BatchedDiffDrive([spec], [0], params, [scenario.perturbations(params)])
    env.reset(start[None])
    policy = AicardiController(spec.input_type, params)
    states, period = [start], 0
    while True:
        out = env.step_held(policy(observe(env.state, period)), np.array([repeat]))
        states.append(out.final_state[0])
        period += 1
        if out.terminated[0] or out.truncated[0]:
            return np.array(states)


def _same_trajectory(train_states, suite_states, length, repeat):
    """The training path's period ends against the suite's states at the same steps of ΔT."""
    steps = np.minimum(np.arange(len(train_states)) * repeat, length)
    assert steps[-1] == length and len(train_states) == math.ceil(length / repeat) + 1
    np.testing.assert_array_equal(train_states, suite_states[steps])


@pytest.mark.parametrize("repeat", [1, 4])
@pytest.mark.parametrize(("input_type", "params"), [("U", DEFAULT_PARAMS), ("Omega", DEFAULT_PARAMS), ("U", TURTLEBOT3_BURGER)])
def test_one_robot_follows_the_same_trajectory_through_training_and_a_suite_scenario(input_type, params, repeat):
    """A latency, a wheel and track mismatch and observation noise, through both paths.

    The latency and the mismatch are the simulator's, so both paths run them through the same
    code and the trajectories are equal outright. The noise is drawn from different streams by
    design: training from the member's ``obs-noise`` stream at the training step, the suite from
    one stream per test index at each query (common random numbers across policies). So the test
    shows (1) with the noise off, the suite's own rollout and the training loop are equal; (2) with
    the noise on and the suite fed the training stream, they are equal again: the same object
    applied by the same code; (3) the suite's own stream gives another, equally noisy trajectory."""
    spec = RobotSpec(InputType(input_type), "c8", 1.0)
    quiet = Scenario("probe", radius=0.7, latency=0.03, wheel_radius_scale=1.04, half_track_scale=0.97)
    noisy = Scenario("probe", radius=0.7, latency=0.03, wheel_radius_scale=1.04, half_track_scale=0.97, **NOISE)
    controller = AicardiController(spec.input_type, params)

    # (1) noise off: the suite's own rollout
    starts, (suite,) = run_scenario(controller, quiet, [spec], 1, repeat, params)
    exact = lambda states, period: states  # noqa: E731
    _same_trajectory(_train_path(spec, quiet, params, starts[0], repeat, exact), suite.trajectories.states[0], suite.trajectories.lengths[0], repeat)
    assert np.array_equal(suite.trajectories.states[0, :7], np.repeat(starts, 7, axis=0))  # 6 steps of latency: the robot stands still

    # (2) noise on, one stream: the trainer's observer, and the suite's observed policy on the same draws
    config = TrainConfig(seed=5, robot=params, latency_min=0.03, latency_max=0.03, **NOISE)
    observer = Observer([config], np.ones((1, 2)))
    assert observer.noise[0] == noisy.perturbations(params).noise
    draws = rng.StepDraws(rng.stream_keys([config.seed], OBS_NOISE_STREAM), 3, normal=True).at
    seen = held_policy(ObservedPolicy(controller, noisy.perturbations(params).noise, draws), repeat)
    (shared,) = validate_starts(seen, [spec], starts, params, noisy.perturbations(params))
    trained = _train_path(spec, noisy, params, starts[0], repeat, lambda states, period: observer.observe(states, period))
    _same_trajectory(trained, shared.trajectories.states[0], shared.trajectories.lengths[0], repeat)

    # (3) the suite's own noise stream: other draws, so another path from the same start
    _, (own,) = run_scenario(controller, noisy, [spec], 1, repeat, params)
    assert not np.array_equal(np.nan_to_num(own.trajectories.states), np.nan_to_num(shared.trajectories.states))


def test_a_randomised_training_robot_and_a_fixed_one_step_alike_when_their_draws_agree():
    """Training draws its mismatch per episode; a suite fixes it. With the factor a training
    episode drew, the fixed robot drives the same path (the draws are the only difference)."""
    spec = RobotSpec("Omega", "c8", 1.0)
    drawn = BatchedDiffDrive([spec], [3], DEFAULT_PARAMS, [DomainSpec((4, 4), 0.1, 0.1)])
    scale_r = drawn.domain.wheel_radius[0] / DEFAULT_PARAMS.wheel_radius
    scale_b = drawn.domain.half_track[0] / DEFAULT_PARAMS.half_track
    fixed = BatchedDiffDrive([spec], [3], DEFAULT_PARAMS, [Perturbations(Latency(4, 4), ModelMismatch(float(scale_r), float(scale_b)))])
    np.testing.assert_allclose(fixed.domain.wheel_radius, drawn.domain.wheel_radius, rtol=1e-15)
    start = np.array([[0.3, 0.6, -0.4]])
    drawn.reset(start)
    fixed.reset(start)
    policy = AicardiController("Omega")
    for _ in range(50):
        a, b = drawn.step_held(policy(drawn.state), np.array([3])), fixed.step_held(policy(fixed.state), np.array([3]))
        np.testing.assert_allclose(a.final_state, b.final_state, rtol=1e-12, atol=1e-15)


# --- the mechanisms ------------------------------------------------------------------------------------


def _schedule_by_concatenation(sent, command, delay, repeat, longest):
    """The delay line as it was written before the ring (``ddrive.sim.domain`` until issue 27)."""
    depth = int(max(1, math.ceil(longest / int(repeat.min())))) if longest > 0 else 1
    if sent is None or sent.shape[1] < depth:
        sent = np.zeros((len(command), depth, 2))
    behind, switch = delay // repeat, delay % repeat
    history = np.concatenate([command[:, None, :], sent], axis=1)
    rows = np.arange(len(command))
    second, first = history[rows, behind], history[rows, np.minimum(behind + 1, history.shape[1] - 1)]
    return history[:, : sent.shape[1]].copy(), (first, switch, second)


def test_the_delay_ring_schedules_and_checkpoints_as_the_concatenated_history_did():
    gen = np.random.default_rng(11)
    n, longest = 5, 23
    delay = gen.integers(0, longest + 1, n)
    ring, sent = CommandDelay(n, longest), None
    for period in range(200):
        repeat = np.full(n, 3) if period < 120 else gen.integers(3, 9, n)
        command = gen.normal(size=(n, 2))
        sent, expected = _schedule_by_concatenation(sent, command, delay, repeat, longest)
        got = ring.schedule(command, delay, repeat)
        for a, b in zip(expected, got, strict=True):
            assert np.array_equal(a, b)
        assert np.array_equal(ring.sent, sent)
        if period % 37 == 5:  # a new episode of two robots
            ring.clear(np.array([1, 3]))
            sent[[1, 3]] = 0.0
        if period % 50 == 49:  # a resumed run restores the commands on their way
            ring = CommandDelay(n, longest)
            ring.sent = sent
            assert np.array_equal(ring.sent, sent)


def test_start_distributions_place_training_and_suite_starts_alike():
    """A training robot's starts at radius r and a suite's circle at r come from one mapping."""
    u = rng.uniforms(rng.stream_keys(range(300), "probe"), 0, 3)
    suite = Scenario("c", radius=1.5).perturbations().starts.states(u, DEFAULT_PARAMS)
    np.testing.assert_allclose(np.hypot(suite[:, 1], suite[:, 2]), 1.5)
    env = BatchedDiffDrive([RobotSpec()] * 300, list(range(300)), DEFAULT_PARAMS, [Perturbations(starts=StartDistribution("circle", 0.5, 2.0))] * 300)
    radius = np.hypot(env.state[:, 1], env.state[:, 2])
    assert radius.min() >= 0.5 - 1e-12 and radius.max() <= 2.0 + 1e-12
    same = StartDistribution("circle", 0.5, 2.0).states(rng.uniforms(rng.stream_keys(range(300), "spawn"), 0, 3), DEFAULT_PARAMS)
    assert np.array_equal(same, env.state)


def test_the_trainers_domain_spec_and_the_switches_objects_build_the_same_training_robot():
    """``domain_spec(config)`` (what the trainer hands the environment today) and
    ``perturbations_of(config)`` step the same robots bit for bit, restarts and far starts included."""
    from ddrive.learn.recipes import recipe_fields
    from ddrive.learn.trainer import domain_spec

    robust = recipe_fields("parking+relnoise+td3+obsnoise+delay+lastact+mismatch+farstart")
    configs = [TrainConfig(**robust, input_type=i, seed=s, spawn=spawn) for i, s, spawn in (("U", 0, "circle"), ("Omega", 1, "disk"), ("U", 2, "disk"))]
    envs = [BatchedDiffDrive([c.robot_spec for c in configs], [c.seed for c in configs], DEFAULT_PARAMS, domains) for domains in (
        [domain_spec(c) for c in configs], [perturbations_of(c) for c in configs])]
    gen = np.random.default_rng(9)
    for _ in range(400):
        actions, repeat = gen.normal(0, 2, (3, 2)) * np.array([1.0, 0.5]), gen.integers(1, 6, 3)
        a, b = (env.step_held(actions, repeat) for env in envs)
        for field in ("state", "final_state", "reward", "terminated", "omega_v", "executed", "episode_index"):
            assert np.array_equal(getattr(a, field), getattr(b, field)), field
    assert envs[0].episode_index.min() > 0  # every robot restarted at least once
    assert np.array_equal(envs[0].domain.sent, envs[1].domain.sent)
