"""The four indicators against hand-computed trajectories, and the validation tests."""

import math

import numpy as np
import pytest

from ddrive.evaluate.indicators import evaluation_start_states, indicators, validate
from ddrive.sim.env import RobotSpec
from ddrive.sim.rollout import Trajectories, constant_policy

NAN = np.nan


def test_indicators_by_hand_with_an_early_end():
    # test 0: N = 2, states q0..q2; test 1: N = 1 (escaped), padded with NaN
    states = np.array(
        [
            [[0.5, 1.0, 0.0], [0.2, 0.5, 0.5], [0.0, 0.0, 0.1]],
            [[1.0, 2.0, 0.0], [1.0, 3.0, 0.0], [NAN, NAN, NAN]],
        ]
    )
    omega_v = np.array([[[1.0, 0.5], [0.0, 0.2]], [[2.0, 1.0], [NAN, NAN]]])
    traj = Trajectories(states, omega_v, omega_v, np.zeros((2, 2)), np.array([2, 1]), np.array([False, True]))
    j = indicators(traj)
    # test 0: Σ(x²+y²) = 1 + 0.5 + 0.01; Σ(θ²+x²+y²) = 1.25 + 0.54 + 0.01; Σ k·(…) = 0.54 + 0.02; Σ(v²+ω²) = 1.25 + 0.04
    assert j["J_xy"][0] == pytest.approx(1.51 / 2)
    assert j["J_q"][0] == pytest.approx(1.80 / 2)
    assert j["J_qk"][0] == pytest.approx(0.56 / 2)
    assert j["J_a"][0] == pytest.approx(1.29 / 2)
    # test 1: N = 1: states q0, q1 count; the one action u0 counts
    assert j["J_xy"][1] == pytest.approx(4.0 + 9.0)
    assert j["J_q"][1] == pytest.approx(5.0 + 10.0)
    assert j["J_qk"][1] == pytest.approx(10.0)
    assert j["J_a"][1] == pytest.approx(5.0)


def test_evaluation_start_states_are_fixed_and_on_the_circle():
    a, b = evaluation_start_states(10), evaluation_start_states(20)
    assert np.array_equal(a, b[:10])
    assert np.hypot(a[:, 1], a[:, 2]) == pytest.approx(np.ones(10))


def test_zero_policy_indicators_are_closed_form():
    result = validate(constant_policy([0.0, 0.0]), RobotSpec("U", "c1", 1.0), n_tests=10)
    starts = evaluation_start_states(10)
    assert result.indicators["J_xy"] == pytest.approx(np.full(10, 801 / 800))
    assert result.indicators["J_q"] == pytest.approx((starts[:, 0] ** 2 + 1) * 801 / 800)
    assert result.indicators["J_qk"] == pytest.approx((starts[:, 0] ** 2 + 1) * (800 * 801 / 2) / 800)
    assert np.all(result.indicators["J_a"] == 0)
    assert not result.success.any() and not result.escaped.any()
    assert result.means()["success_rate"] == 0.0


def test_an_escaping_policy_is_marked_and_stops():
    # drive at 1 m/s with ω = 0 from the unit circle: every test whose heading points outward leaves the world
    result = validate(constant_policy([0.0, 1.0]), RobotSpec("U", "c1", 1.0), n_tests=10)
    lengths = result.trajectories.lengths
    assert result.escaped.any()
    for i in np.flatnonzero(result.escaped):
        final = result.trajectories.states[i, lengths[i]]
        assert max(abs(final[1]), abs(final[2])) >= 2.5
        assert lengths[i] < 800 and result.indicators["J_a"][i] == pytest.approx(1.0)


def test_success_means_the_final_state_is_in_the_goal_region():
    """validate() marks success exactly where the final state has d ≤ 0.05·δ and |θ| ≤ 30°·δ:
    the parking controller drives one run's tests, standing still the other's."""
    from ddrive.evaluate.controllers import AicardiController
    from ddrive.evaluate.indicators import validate_many

    spec = RobotSpec("U", "c1", 1.0)
    parker = AicardiController("U")

    def policy(states):
        return np.concatenate([parker(states[:10]), np.zeros((10, 2))])

    parked, still = validate_many(policy, [spec, spec], n_tests=10)
    for result in (parked, still):
        final = result.trajectories.states[np.arange(10), result.trajectories.lengths]
        by_hand = (np.hypot(final[:, 1], final[:, 2]) <= 0.05) & (np.abs(final[:, 0]) <= math.radians(30))
        assert result.success.tolist() == by_hand.tolist()
        np.testing.assert_allclose(result.final_d, np.hypot(final[:, 1], final[:, 2]))
    assert parked.success.all() and not still.success.any()  # the unit circle is far from the goal
