"""The native engine's held-action loop in C against the NumPy environment, bit for bit.

The NumPy environment is the definition (its rewards and kinematics are checked against hand
computations in test_env.py and test_rewards.py); the C loop must reproduce every output of
``BatchedDiffDrive.step_held`` exactly, and a native run must not depend on which of the two
stepped it.
"""

from __future__ import annotations

import copy
import logging

import numpy as np
import pytest
import torch
from native_support import requires_native

from ddrive.learn.config import TrainConfig
from ddrive.learn.recipes import recipe_fields
from ddrive.learn.trainer import PopulationTrainer
from ddrive.sim.env import BatchedDiffDrive, RobotSpec
from ddrive.sim.model import DEFAULT_PARAMS, DiffDriveParams

pytestmark = requires_native

FIELDS = ("state", "final_state", "reward", "terminated", "truncated", "applied_action", "omega_v", "in_goal", "episode_index", "episode_step")


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def _pair(specs: list[RobotSpec], params: DiffDriveParams = DEFAULT_PARAMS) -> tuple[BatchedDiffDrive, BatchedDiffDrive]:
    from ddrive.learn.native.held import NativeHeldLoop

    numpy_env = BatchedDiffDrive(specs, list(range(len(specs))), params)
    native_env = copy.deepcopy(numpy_env)
    native_env.held_period_loop = NativeHeldLoop(native_env)
    return numpy_env, native_env


def _compare(numpy_env, native_env, periods: int, seed: int, max_repeat: int, action_scale: float) -> dict[str, int]:
    """Step both with the same random actions and periods; count what happened along the way."""
    gen = np.random.default_rng(seed)
    n = numpy_env.n_robots
    seen = {"terminated": 0, "truncated": 0, "in_goal": 0, "wrapped": 0}
    limits = np.where(np.isfinite(numpy_env.limits), numpy_env.limits, action_scale)
    drift = gen.normal(0, 1, (n, 2))  # each robot keeps a heading of its own, so some leave the world
    for period in range(periods):
        actions = (drift + 0.5 * gen.normal(0, 1, (n, 2))) * limits
        repeat = gen.integers(1, max_repeat + 1, n)
        before = numpy_env.state[:, 0].copy()
        expected, got = numpy_env.step_held(actions, repeat), native_env.step_held(actions, repeat)
        for field in FIELDS:
            assert _same_bits(getattr(expected, field), getattr(got, field)), (period, field)
        assert _same_bits(numpy_env.episode_step, native_env.episode_step) and _same_bits(numpy_env.state, native_env.state)
        seen["terminated"] += int(expected.terminated.sum())
        seen["truncated"] += int(expected.truncated.sum())
        seen["in_goal"] += int(expected.in_goal.sum())
        seen["wrapped"] += int((np.abs(expected.final_state[:, 0] - before) > np.pi).sum())
    return seen


def test_every_cost_delta_and_input_type_steps_the_same_bits_as_numpy():
    specs = [
        RobotSpec(i, f"c{c}", d, profile)
        for c in range(1, 9) for d in (0.8, 1.0, 1.2) for i, profile in (("U", "bounded"), ("Omega", "bounded"), ("U", "paper"), ("Omega", "paper"))
    ]
    numpy_env, native_env = _pair(specs, DiffDriveParams(max_episode_steps=120))  # short episodes: many time limits
    seen = _compare(numpy_env, native_env, periods=300, seed=1, max_repeat=12, action_scale=4.0)
    # The comparison covered what can happen in a period: leaving the world, the time limit, θ wrapping.
    assert seen["terminated"] > 20 and seen["truncated"] > 20 and seen["wrapped"] > 20, seen


def test_near_the_goal_the_bonus_and_thresholds_step_the_same_bits():
    specs = [RobotSpec("U", f"c{c}", d) for c in range(1, 9) for d in (0.8, 1.0, 1.2)]
    numpy_env, native_env = _pair(specs)
    gen = np.random.default_rng(5)
    near = np.column_stack([gen.normal(0, 0.3, len(specs)), gen.normal(0, 0.03, len(specs)), gen.normal(0, 0.03, len(specs))])
    numpy_env.reset(near)
    native_env.reset(near)
    seen = _compare(numpy_env, native_env, periods=60, seed=2, max_repeat=3, action_scale=1.0)
    assert seen["in_goal"] > 20  # robots sat inside Q_s, where every cost's goal branch applies


def test_a_native_run_is_the_same_whichever_loop_steps_its_held_actions():
    configs = [TrainConfig(**recipe_fields("parking+relnoise+td3"), input_type=i, cost=c, seed=s, steps=900, engine="native")
               for i, c, s in (("U", "c8", 0), ("Omega", "c5", 1), ("U", "c3", 2))]
    with_c = PopulationTrainer(configs)
    with_numpy = PopulationTrainer(configs)
    assert with_c.env.held_period_loop is not None
    with_numpy.env.held_period_loop = None
    with_c.run()
    with_numpy.run()
    for name in ("actor", "critic", "critic_target"):
        assert torch.equal(getattr(with_c.nets, name), getattr(with_numpy.nets, name)), name
    assert _same_bits(with_c.env.state, with_numpy.env.state) and with_c.env.episode_index.sum() > 3


def test_where_the_c_loop_would_differ_from_numpy_the_engine_keeps_numpy(monkeypatch, caplog):
    from ddrive.learn.native import held

    exact, exact_period = held.NativeHeldLoop.__call__, held.NativeHeldLoop.period

    def one_ulp_off(self, *args):
        reward, *rest = exact(self, *args)
        return (np.nextafter(reward, np.inf), *rest)

    def period_one_ulp_off(self, *args):
        applied, omega_v, reward, *rest = exact_period(self, *args)
        return (applied, omega_v, np.nextafter(reward, np.inf), *rest)

    monkeypatch.setattr(held.NativeHeldLoop, "__call__", one_ulp_off)
    monkeypatch.setattr(held.NativeHeldLoop, "period", period_one_ulp_off)
    held._mismatch.cache_clear()
    try:
        with caplog.at_level(logging.WARNING, logger="ddrive"):
            trainer = PopulationTrainer([TrainConfig(**recipe_fields("parking"), steps=300, engine="native")])
        assert trainer.env.held_period_loop is None
        assert "steps held actions with NumPy: its C loop gave another reward than NumPy's in period 0 of the probe" in caplog.text
    finally:
        held._mismatch.cache_clear()


def test_the_torch_engine_keeps_the_numpy_loop():
    assert PopulationTrainer([TrainConfig(**recipe_fields("parking"), steps=300)]).env.held_period_loop is None


@pytest.mark.parametrize("repeat", [1, 10])
def test_held_steps_sum_the_rewards_of_a_closed_form_straight_drive(repeat):
    """Independent of NumPy: θ = 0, v constant, c1 on x only, so each step's reward is −x²."""
    numpy_env, native_env = _pair([RobotSpec("U", "c1", 1.0, "paper")])
    start = np.array([[0.0, -1.0, 0.0]])
    native_env.reset(start)
    v, dt = 2.0, native_env.params.dt
    out = native_env.step_held(np.array([[0.0, v]]), np.array([repeat]))
    xs = -1.0 + v * dt * np.arange(1, repeat + 1)
    assert out.final_state[0, 1] == pytest.approx(xs[-1], abs=1e-12)
    assert out.reward[0] == pytest.approx(-(xs**2).sum(), rel=1e-12)
    assert out.episode_step[0] == repeat
