"""The upper bounds of every number a run, a validation or a rollout takes: what the store, the
engines and the machine can hold, refused before any work with the bound in the message; and the
heading wrap, exact for any finite heading and the same bits as ever for ordinary ones."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ddrive.errors import ConfigError
from ddrive.learn.config import TrainConfig
from ddrive.sim.demo import constant_action_rollout
from ddrive.sim.domain import DomainSpec, EpisodeDomains
from ddrive.sim.model import DEFAULT_PARAMS, TURTLEBOT3_BURGER, euler_step, wrap_angle

HUGE_HEADING = 2.0**53  # model.HUGE_HEADING: up to here the wrap is the one every stored result used
ACTION_MAX = 1e6  # demo.ACTION_MAX


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"seed": 2**63}, "seed must be at most 9223372036854775807"),
        ({"seed": 10**30}, "seed must be at most 9223372036854775807"),
        ({"latency_max": 1e9}, r"latency_max must be at most the episode's length, 4 s \(800 steps"),
        ({"latency_max": 4.01}, "latency_max must be at most the episode's length"),
        ({"latency_max": 1e308}, "latency_max must be at most"),
        ({"last_actions": 10_000_000}, "last_actions must be at most 800 with engine torch"),
        ({"last_actions": 30, "engine": "native"}, "last_actions must be at most 29 with engine native"),
        ({"last_actions": 30, "engine": "native", "observation": "sincos"}, "last_actions must be at most 29 with engine native"),
        ({"actor_hidden": (4096,) * 64}, "actor_hidden must have at most 8 hidden layers of at most 4096 units, got 64"),
        ({"critic_hidden": (8192,)}, "critic_hidden must have at most 8 hidden layers of at most 4096 units"),
        ({"actor_hidden": (64,) * 8, "engine": "native"}, "the native engine needs 1 to 7 hidden layers"),
        ({"batch_size": 10**9}, r"^batch_size must be at most 100000 \(the replay memory's size\), got 1000000000$"),
        ({"memory_size": 10**9}, "memory_size must be at most 53687091"),
        ({"steps": 10**9 + 1}, "steps must be at most 1000000000"),
        ({"action_repeat": 801}, "action_repeat must be at most 800"),
        ({"policy_delay": 10**10}, "policy_delay must be at most 1000000000"),
        ({"noise_anneal_steps": 10**10}, "noise_anneal_steps must be at most 1000000000"),
    ],
)
def test_numbers_beyond_their_bound_are_refused_with_the_bound(fields, message):
    with pytest.raises(ConfigError, match=message):
        TrainConfig(**fields)


def test_the_bounds_themselves_are_accepted():
    from ddrive.learn.config import last_actions_max

    assert TrainConfig(seed=2**63 - 1).seed == 2**63 - 1
    assert TrainConfig(latency_max=4.0).latency_steps == (0, 800)
    assert TrainConfig(robot_preset="turtlebot3-burger", latency_max=15.0).latency_steps == (0, 3000)  # its episodes last 15 s
    assert TrainConfig(last_actions=800).last_actions == 800
    assert TrainConfig(last_actions=29, engine="native").last_actions == 29
    assert TrainConfig(actor_hidden=(4096,) * 8).actor_hidden == (4096,) * 8
    assert TrainConfig(batch_size=100_000).batch_size == 100_000
    assert TrainConfig(action_repeat=800).action_repeat == 800
    # the burger's 3,000-step episodes: the replay memory (100,000 rows within 2 GiB) bounds it first
    assert last_actions_max(100_000, TURTLEBOT3_BURGER.max_episode_steps) == 1339


def test_the_batch_size_message_names_what_the_user_set_not_memory_size():
    with pytest.raises(ConfigError) as error:
        TrainConfig(batch_size=10**9)
    assert "memory_size" not in str(error.value) and "100000" in str(error.value)


def test_a_latency_beyond_the_episode_is_refused_by_the_domains_too():
    with pytest.raises(ConfigError, match=r"latency steps must satisfy 0 <= low <= high <= 800"):
        EpisodeDomains([DomainSpec(latency_steps=(0, 200_000_000_000))], [0], DEFAULT_PARAMS, np.array([False]))
    EpisodeDomains([DomainSpec(latency_steps=(0, 800))], [0], DEFAULT_PARAMS, np.array([False]))


def _old_wrap_angle(theta):
    """``model.wrap_angle`` before huge headings were wrapped exactly: what every stored result used."""
    wrapped = np.mod(np.asarray(theta) + np.pi, 2 * np.pi) - np.pi
    return np.where(wrapped >= np.pi, wrapped - 2 * np.pi, wrapped)


def test_ordinary_headings_wrap_to_the_same_bits_as_before():
    gen = np.random.default_rng(7)
    ordinary = np.concatenate([
        gen.uniform(-np.pi, np.pi, 200_000),
        gen.uniform(-50, 50, 200_000),
        np.pi + gen.normal(0, 1e-9, 10_000), -np.pi + gen.normal(0, 1e-9, 10_000),
        np.array([0.0, -0.0, np.pi, -np.pi, 2 * np.pi, -2 * np.pi, 5e-324, -5e-324, 1e-300, -1e-17, np.nextafter(np.pi, 0), HUGE_HEADING, -HUGE_HEADING]),
        np.ldexp(gen.uniform(-1, 1, 100_000), gen.integers(-60, 54, 100_000)),  # every scale up to 2**53
    ])
    assert np.abs(ordinary).max() <= HUGE_HEADING
    assert _old_wrap_angle(ordinary).tobytes() == wrap_angle(ordinary).tobytes()
    # the step's own wraps: headings plus ΔT·ω at every action either profile gives
    q = np.column_stack([gen.uniform(-np.pi, np.pi, 50_000), gen.uniform(-2.5, 2.5, (50_000, 2))])
    u = np.column_stack([gen.normal(0, 10.0 ** gen.integers(-3, 12, 50_000)), gen.normal(0, 1, 50_000)])
    theta = q[:, 0] + DEFAULT_PARAMS.dt * u[:, 0]
    assert euler_step(q, u)[:, 0].tobytes() == _old_wrap_angle(theta).tobytes()
    for scalar in (0.1, -3.0, 7.5, 1e15):
        assert wrap_angle(scalar).tobytes() == _old_wrap_angle(scalar).tobytes()


@pytest.mark.parametrize("theta", [1e308, -1e308, 1.7976931348623157e308, 1e22, -1e22, 2.0**60, 2.0**53 + 2, 3e17])
def test_huge_headings_wrap_to_the_direction_they_name(theta):
    wrapped = float(wrap_angle(np.array(theta)))
    assert -math.pi <= wrapped < math.pi
    assert math.cos(wrapped) == pytest.approx(math.cos(theta), abs=1e-12)
    assert math.sin(wrapped) == pytest.approx(math.sin(theta), abs=1e-12)
    assert float(wrap_angle(theta)) == wrapped  # a scalar as an array


def test_wrap_heading_wraps_only_headings_outside_the_interval():
    from ddrive.sim.model import wrap_heading

    states = np.array([[0.1, 0.5, 0.0], [-np.pi, 0.0, 1.0], [np.pi, 0.0, 0.0], [10.0, 1.0, 2.0], [1e308, 0.0, 0.0]])
    out = wrap_heading(states)
    assert out[:2].tobytes() == states[:2].tobytes() and out[:, 1:].tobytes() == states[:, 1:].tobytes()
    assert out[2, 0] == -np.pi and out[3, 0] == pytest.approx(10.0 - 4 * np.pi)
    assert ((out[:, 0] >= -np.pi) & (out[:, 0] < np.pi)).all()


def test_a_rollout_wraps_a_huge_start_heading_and_keeps_an_ordinary_one():
    huge = constant_action_rollout([0.5, 0.2], start=[1e308, 0.3, 0.0], steps=2)
    assert -math.pi <= huge.rows[0]["theta"] < math.pi and -math.pi <= huge.start[0] < math.pi
    assert huge.rows[0]["theta"] == pytest.approx(math.atan2(math.sin(1e308), math.cos(1e308)))
    plain = constant_action_rollout([0.5, 0.2], start=[0.1, 0.3, 0.0], steps=2)
    assert plain.rows[0]["theta"] == 0.1 and plain.start == [0.1, 0.3, 0.0]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"action": [0.0, 1e200], "profile": "paper", "cost": "c1"}, "action components must each be at most 1e\\+06"),
        ({"action": [-1e7, 0.0]}, "at most 1e\\+06"),
        ({"action": [0.0, 0.0], "start": [0.0, 3.0, 0.0]}, "start x and y must lie in the world"),
        ({"action": [0.0, 0.0], "seed": 2**63}, "seed must be an integer from 0 to 9223372036854775807"),
        ({"action": [0.0, 0.0], "seed": -1}, "seed must be an integer from 0"),
    ],
)
def test_a_rollout_refuses_numbers_beyond_their_bounds(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        constant_action_rollout(**kwargs)


def test_the_largest_actions_keep_every_reward_of_every_cost_finite():
    for cost in (f"c{i}" for i in range(1, 9)):
        for input_type in ("U", "Omega"):
            for start in ([0.0, 2.5, 2.5], [3.0, -2.5, 0.0], [0.0, 0.0, 0.0]):
                report = constant_action_rollout([ACTION_MAX, -ACTION_MAX], input_type=input_type, cost=cost, profile="paper", start=start, steps=800)
                assert all(math.isfinite(r["reward"]) for r in report.rows[1:]) and math.isfinite(report.total_reward), (cost, input_type, start)


def test_validation_tests_are_bounded_by_the_robots_in_memory_log(trained_store, monkeypatch):
    from ddrive.runs import validation

    def reached(*args, **kwargs):
        raise AssertionError("the rollout ran")

    store, result = trained_store
    before = (result.path / "eval" / "tests.mcap").read_bytes()
    monkeypatch.setattr(validation, "validate_many", reached)
    for n in (1310, 100_000):
        with pytest.raises(ConfigError, match=r"tests must be between 1 and 1309, got"):
            validation.evaluate_runs([result.path], store, n)
    with pytest.raises(ConfigError, match=r"tests must be between 1 and 349, got 350"):
        validation.evaluate_controller("aicardi", "U", 1.0, store, 350, "turtlebot3-burger")
    assert (result.path / "eval" / "tests.mcap").read_bytes() == before
    assert validation.max_tests(DEFAULT_PARAMS) == 1309 and validation.max_tests(TURTLEBOT3_BURGER) == 349
