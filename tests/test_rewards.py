"""Every cost at hand-computed states, on both sides of every threshold and at the world's edge."""

import math

import numpy as np
import pytest

from ddrive.errors import ConfigError
from ddrive.sim.rewards import COSTS, VICINITY, c_out, c_s, in_goal, reward, thresholds, vicinity

FAR = np.array([0.5, 0.3, -0.4])  # d = 0.5, α = 0.5
FAR_PREV = np.array([0.7, 0.6, 0.0])  # d = 0.6, α = 0.7


@pytest.mark.parametrize(
    ("cost", "expected"),
    [
        ("c1", 0.25 + 0.09 + 0.16),
        ("c2", 0.7 * 0.5 + 0.3 * 0.25),
        ("c3", 0.5 + 200 * 0.7),
        ("c4", 0.25),
        ("c5", 100 * (0.5 - 0.6)),
        ("c6", -1.0),
        ("c7", 0.5 * 0.5 + 0.5 * 0.25),
        ("c8", 80 * (0.5 - 0.6) + 20 * (0.5 - 0.7)),
    ],
)
def test_costs_away_from_the_goal(cost, expected):
    assert float(COSTS[cost](FAR, FAR_PREV, 1.0)) == pytest.approx(expected, abs=1e-12)


NEAR_ALIGNED = np.array([0.1, 0.03, 0.0])  # d = 0.03 < 0.05, α = 0.1 < 30°
NEAR_MISALIGNED = np.array([1.0, 0.03, 0.0])  # d = 0.03, α = 1.0 > 30°


@pytest.mark.parametrize(
    ("cost", "aligned", "misaligned"),
    [
        ("c1", 0.01 + 0.0009 - 100, 1.0 + 0.0009),
        ("c2", 0.7 * 0.03 + 0.3 * 0.01 - 100, 0.7 * 0.03 + 0.3),
        ("c3", 0.1 + 200 * 0.03 - 100, 1.0 + 200 * 0.03),
        ("c4", 0.0009 - 100, 0.0009 - 100),
        ("c5", -100.0, -100.0),
        ("c6", -100.0, -100.0),
        ("c7", 0.03 * 0.03 + 0.97 * 0.01 - 100, 0.03 * 0.03 + 0.97 * 1.0),
        ("c8", -100.0, -50.0),
    ],
)
def test_costs_near_the_goal(cost, aligned, misaligned):
    assert float(COSTS[cost](NEAR_ALIGNED, FAR_PREV, 1.0)) == pytest.approx(aligned, abs=1e-12)
    assert float(COSTS[cost](NEAR_MISALIGNED, FAR_PREV, 1.0)) == pytest.approx(misaligned, abs=1e-12)


@pytest.mark.parametrize("delta", [0.8, 1.0, 1.2])
def test_distance_threshold_both_sides(delta):
    d_s = {0.8: 0.04, 1.0: 0.05, 1.2: 0.06}[delta]
    inside, edge, outside = ([0.0, d_s - 1e-9, 0.0], [0.0, d_s, 0.0], [0.0, d_s + 1e-9, 0.0])
    prev = [0.0, 0.5, 0.0]
    # Q_s uses d ≤ d_s: the edge is inside.
    assert [bool(in_goal(np.array(q), delta)) for q in (inside, edge, outside)] == [True, True, False]
    assert [float(c_s(np.array(q), delta)) for q in (inside, edge, outside)] == [-100.0, -100.0, 0.0]
    # c4, c5, c6, c8 use d < d_s: the edge is outside.
    assert float(COSTS["c4"](np.array(inside), prev, delta)) == pytest.approx((d_s - 1e-9) ** 2 - 100)
    assert float(COSTS["c4"](np.array(edge), prev, delta)) == pytest.approx(d_s**2)
    assert float(COSTS["c5"](np.array(inside), prev, delta)) == -100.0
    assert float(COSTS["c5"](np.array(edge), prev, delta)) == pytest.approx(100 * (d_s - 0.5))
    assert float(COSTS["c6"](np.array(inside), prev, delta)) == -100.0
    assert float(COSTS["c6"](np.array(edge), prev, delta)) == -1.0
    assert float(COSTS["c8"](np.array(inside), prev, delta)) == -100.0
    assert float(COSTS["c8"](np.array(edge), prev, delta)) == pytest.approx(80 * (d_s - 0.5))


@pytest.mark.parametrize("delta", [0.8, 1.0, 1.2])
def test_orientation_threshold_both_sides(delta):
    alpha_s = math.radians(30 * delta)
    below, edge, above = (np.array([-(alpha_s - 1e-9), 0.01, 0.0]), np.array([alpha_s, 0.01, 0.0]), np.array([alpha_s + 1e-9, 0.01, 0.0]))
    assert [bool(in_goal(q, delta)) for q in (below, edge, above)] == [True, True, False]
    # c8 uses α < α_s for the full bonus: at the edge it gives the half bonus.
    assert [float(COSTS["c8"](q, q, delta)) for q in (below, edge, above)] == [-100.0, -50.0, -50.0]


def test_c6_equal_distance_is_a_penalty_and_c7_weight_saturates():
    q = np.array([0.0, 0.6, 0.0])
    assert float(COSTS["c6"](q, np.array([1.0, 0.0, 0.6]), 1.0)) == 1.0
    assert float(COSTS["c7"](np.array([1.0, 2.0, 0.0]), q, 1.0)) == pytest.approx(2.0)  # γ = 1 beyond d = 1


def test_world_boundary_cost_and_reward():
    on_edge, inside, past = np.array([0.0, 2.5, 0.0]), np.array([0.0, 2.4999, 0.0]), np.array([0.0, 0.0, -2.6])
    assert [float(c_out(q)) for q in (on_edge, inside, past)] == [100.0, 0.0, 100.0]
    # r = −c − c_out: c1 at x = 2.5 is 6.25, so r = −106.25.
    assert float(reward("c1", on_edge, inside, 1.0)) == pytest.approx(-106.25)
    assert float(reward("c6", past, inside, 1.0)) == pytest.approx(-101.0)


def test_costs_work_on_batches_and_per_robot_deltas():
    gen = np.random.default_rng(3)
    q_n = gen.uniform(-0.1, 0.1, size=(64, 3))
    q_prev = gen.uniform(-0.1, 0.1, size=(64, 3))
    deltas = gen.choice([0.8, 1.0, 1.2], size=64)
    for name, fn in COSTS.items():
        batch = fn(q_n, q_prev, deltas)
        single = [float(fn(q_n[i], q_prev[i], float(deltas[i]))) for i in range(64)]
        assert batch.shape == (64,)
        assert batch == pytest.approx(single, abs=0), name


def test_delta_table():
    assert {k: (v.d_s, round(math.degrees(v.alpha_s), 9)) for k, v in VICINITY.items()} == {0.8: (0.04, 24.0), 1.0: (0.05, 30.0), 1.2: (0.06, 36.0)}
    assert vicinity(1.2).d_s == 0.06
    d_s, alpha_s = thresholds(np.array([0.8, 1.2]))
    assert d_s.tolist() == [0.04, 0.06]


@pytest.mark.parametrize("bad", [0.9, "big", float("nan"), None])
def test_delta_outside_the_table_is_refused(bad):
    with pytest.raises(ConfigError, match=r"delta.*allowed: 0\.8, 1\.0, 1\.2"):
        vicinity(bad)
    with pytest.raises(ConfigError, match="allowed"):
        thresholds(np.array([0.8, 0.9]))


def test_unknown_cost_is_refused():
    with pytest.raises(ConfigError, match="'c9'.*'c1'.*'c8'"):
        reward("c9", FAR, FAR_PREV, 1.0)
