"""Kinematics against closed-form motion, J, angle wrapping, world bounds and spawning."""

import math

import numpy as np
import pytest

from ddrive.errors import ConfigError
from ddrive.sim.model import (
    DiffDriveParams,
    InputType,
    Profile,
    Spawn,
    body_to_wheels,
    effective_limits,
    euler_step,
    outside_world,
    sample_start_states,
    wheels_to_body,
    wrap_angle,
)

DT = 0.005


def integrate(q0, u, steps, dt=DT):
    q = np.array(q0, dtype=float)
    for _ in range(steps):
        q = euler_step(q, u, dt)
    return q


def test_one_euler_step_by_hand():
    # θ = 0.3, v = 0.8, ω = 2: x += 0.005·cos(0.3)·0.8, y += 0.005·sin(0.3)·0.8, θ += 0.01
    q = euler_step([0.3, 0.1, -0.2], [2.0, 0.8])
    assert q == pytest.approx([0.31, 0.1 + 0.004 * 0.9553364891256060, -0.2 + 0.004 * 0.2955202066613396], abs=1e-15)


def test_straight_line_motion_is_exact():
    q = integrate([math.pi / 4, 0.0, 0.0], [0.0, 0.5], 200)  # 1 s at 0.5 m/s along 45°
    assert q == pytest.approx([math.pi / 4, 0.5 / math.sqrt(2), 0.5 / math.sqrt(2)], abs=1e-12)


def test_rotation_in_place_keeps_position():
    q = integrate([0.0, 0.3, -0.7], [math.pi, 0.0], 200)  # 1 s at π rad/s: half a turn → θ = π ≡ −π
    assert q[1:] == pytest.approx([0.3, -0.7], abs=1e-15)
    assert abs(abs(q[0]) - math.pi) < 1e-9


def arc_error(dt):
    omega, v, duration = 1.0, 0.5, 1.0
    q = integrate([0.0, 0.0, 0.0], [omega, v], round(duration / dt), dt)
    exact = [omega * duration, v / omega * math.sin(omega * duration), v / omega * (1 - math.cos(omega * duration))]
    return np.max(np.abs(q - exact)), v * omega * duration


def test_constant_arc_matches_exact_arc_to_first_order():
    error, scale = arc_error(DT)
    assert 0 < error <= scale * DT  # the Euler error stays within v·ω·T·ΔT
    half_error, _ = arc_error(DT / 2)
    assert error / half_error == pytest.approx(2.0, rel=0.05)  # first order: halving ΔT halves it


def test_j_maps_wheels_to_body_as_printed():
    params = DiffDriveParams()
    u = wheels_to_body(np.array([10.0, 4.0]), params)
    assert u == pytest.approx([0.026 / 0.033 * 6.0, 0.013 * 14.0])


def test_j_round_trip_is_identity():
    gen = np.random.default_rng(1)
    u = gen.normal(size=(100, 2)) * [3.0, 1.0]
    assert body_to_wheels(wheels_to_body(body_to_wheels(u))) == pytest.approx(body_to_wheels(u), abs=1e-12)
    assert wheels_to_body(body_to_wheels(u)) == pytest.approx(u, abs=1e-12)


@pytest.mark.parametrize(
    ("theta", "wrapped"),
    [(0.0, 0.0), (math.pi, -math.pi), (-math.pi, -math.pi), (3 * math.pi / 2, -math.pi / 2), (-1e-20, -1e-20), (7.0, 7.0 - 2 * math.pi)],
)
def test_wrap_angle_lands_in_half_open_interval(theta, wrapped):
    result = float(wrap_angle(theta))
    assert -math.pi <= result < math.pi
    assert result == pytest.approx(wrapped, abs=1e-12)


def test_world_boundary_is_part_of_the_outside():
    q = np.array([[0, 2.5, 0], [0, 2.4999, 0], [1.0, 0, -2.5], [0, -3.0, 0], [0, 2.49, 2.49]])
    assert outside_world(q).tolist() == [True, False, True, True, False]


def test_circle_spawn_is_at_unit_distance_with_uniform_angles():
    states = sample_start_states(np.random.default_rng(0), 20000, Spawn.CIRCLE)
    assert np.hypot(states[:, 1], states[:, 2]) == pytest.approx(np.ones(20000))
    assert states[:, 0].min() >= -math.pi and states[:, 0].max() < math.pi
    assert abs(states[:, 0].mean()) < 0.05 and states[:, 0].std() == pytest.approx(2 * math.pi / math.sqrt(12), rel=0.02)
    bearings = np.arctan2(states[:, 2], states[:, 1])
    assert np.histogram(bearings, bins=8)[0] == pytest.approx(np.full(8, 2500), rel=0.1)


def test_disk_spawn_is_uniform_over_the_disc():
    states = sample_start_states(np.random.default_rng(0), 20000, Spawn.DISK)
    radius = np.hypot(states[:, 1], states[:, 2])
    assert radius.max() <= 1.0
    assert np.mean(radius < 0.5) == pytest.approx(0.25, abs=0.015)  # area fraction of the inner half-radius disc


def test_limits_per_input_type_and_profile():
    assert effective_limits(InputType.U, Profile.BOUNDED) == pytest.approx([math.pi, 1.0])
    assert effective_limits(InputType.OMEGA, Profile.BOUNDED) == pytest.approx([1 / 0.026, 1 / 0.026])
    assert np.isinf(effective_limits("Omega", "paper")).all()


@pytest.mark.parametrize("text", ["U", "u", "Omega", "omega", "Ω"])
def test_input_type_aliases(text):
    assert InputType.parse(text) in (InputType.U, InputType.OMEGA)


def test_bad_parameters_name_the_value():
    with pytest.raises(ConfigError, match="wheel_radius.*-1"):
        DiffDriveParams(wheel_radius=-1)
    with pytest.raises(ConfigError, match="'V'.*'U', 'Omega'"):
        InputType.parse("V")
    with pytest.raises(ConfigError, match="'clipped'.*'bounded', 'paper'"):
        Profile.parse("clipped")
