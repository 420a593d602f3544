"""``graceful``: the smooth control law of Park and Kuipers, as Nav2's Graceful Controller parks.

J. J. Park and B. Kuipers, "A smooth control law for graceful motion of differential wheeled
mobile robots in 2D environment", ICRA 2011. In egocentric polar coordinates of a target pose,
``r`` the distance from the robot to the target, ``φ`` the target's heading and ``δ`` the robot's
heading, both relative to the line of sight from the robot to the target, the law steers along
the curvature

    κ = −1/r · [ k_δ·(δ − arctan(−k_φ·φ)) + (1 + k_φ / (1 + (k_φ·φ)²))·sin δ ]

at the speed v = v_max / (1 + β·|κ|^λ), slowed to v_max·r / slowdown_radius near the target and
kept at least v_min, with ω = κ·v bounded by ω_max (v then follows the curvature). Nav2's
``nav2_graceful_controller`` (``SmoothControlLaw``, ``GracefulController``) wraps the law in
what this module does too, with its documented defaults:

- **initial rotation**: while the direction to the target is more than
  ``initial_rotation_tolerance`` from the heading, rotate in place first, at
  ω = rotation_scaling_factor · angle · ω_max, at least ``v_angular_min_in_place``;
- ``prefer_final_rotation``: within ``max_lookahead`` of the goal, the target's heading is the line
  of sight, so the robot drives straight to the goal position;
- **final rotation**: once within the goal tolerance, it rotates in place to the goal heading;
- **the goal checker**: once position and heading are both within tolerance, zero velocity
  (``shared.GoalLatch``).

A parking task has no path: the path is taken as the straight line from the robot to the goal
(what a planner gives in free space), so beyond ``max_lookahead`` the motion target is the pose on
it ``max_lookahead`` away, facing along it (φ = 0, r = max_lookahead), and within it the goal.
Backward motion is off, as in Nav2's defaults. v_max and ω_max are the robot preset's limits; the
command is then saturated to the input type's limits, curvature kept.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ddrive.errors import ConfigError
from ddrive.evaluate.controllers.shared import GoalLatch, GoalTolerance, check_positive, saturate
from ddrive.sim.model import DEFAULT_PARAMS, DiffDriveParams, InputType, wrap_angle

REVISION = 2
"""Bumped whenever the commands change for the same options (a league's saved rows of an older
revision are computed again): 2, the motion target beyond the lookahead (2026-12-22)."""


@dataclass(frozen=True)
class GracefulOptions:
    """The law's constants and Nav2's wrapping of it. The defaults are those of docs.nav2.org's
    Graceful Controller page (k_φ 3.0, k_δ 2.0, β 0.2, λ 2.0; Nav2's example parameter file has
    2.0, 1.0, 0.4, 2.0), but for ``slowdown_radius`` and the goal tolerance (``shared.GoalTolerance``)."""

    k_phi: float = 3.0
    """k_φ: how fast φ converges relative to r (0: a pure waypoint follower)."""
    k_delta: float = 2.0
    """k_δ: the gain of the heading feedback (the fast subsystem)."""
    beta: float = 0.2
    """β: how fast the speed drops as the curvature grows."""
    lam: float = 2.0
    """λ: the sharpness of that drop (≥ 1)."""
    v_linear_min: float = 0.1
    """The least forward speed while following the law (m/s)."""
    slowdown_radius: float = 0.2
    """Within this distance of the target the speed falls in proportion to the distance (m). Nav2's
    default, 1.5 m, is for robots at 0.5 m/s with no time limit: on the paper robot it parks 2.5 %
    of the nominal tests within the 4-s episode (the robot is still slowing down); 0.2 m parks them all."""
    initial_rotation: bool = True
    """Rotate in place toward the target before following the law."""
    initial_rotation_tolerance: float = 0.75
    """The heading error to the target's direction above which the robot first rotates in place (rad)."""
    prefer_final_rotation: bool = True
    """Near the goal, drive straight to its position and rotate to its heading at the end."""
    max_lookahead: float = 1.0
    """Within this distance of the goal, ``prefer_final_rotation`` applies (m)."""
    rotation_scaling_factor: float = 0.5
    """Rotation in place at this fraction of angle·ω_max."""
    v_angular_min_in_place: float = 0.25
    """The least yaw rate of a rotation in place (rad/s)."""
    goal: GoalTolerance = field(default_factory=GoalTolerance)
    """Where the goal checker stops the robot."""

    def __post_init__(self) -> None:
        check_positive(self, ("k_delta", "beta", "lam", "slowdown_radius", "max_lookahead", "rotation_scaling_factor"), ("k_phi", "v_linear_min", "initial_rotation_tolerance", "v_angular_min_in_place"))
        if self.lam < 1:
            raise ConfigError(f"lam must be >= 1, got {self.lam!r}")


def egocentric(states: np.ndarray, target_heading: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(r, φ, δ) of a target at the origin with heading ``target_heading``, from states [θ, x, y]."""
    theta, x, y = states[:, 0], states[:, 1], states[:, 2]
    line_of_sight = np.arctan2(y, -x)  # minus the bearing of the goal from the robot, as Nav2 writes it
    return np.hypot(x, y), wrap_angle(target_heading + line_of_sight), wrap_angle(theta + line_of_sight)


def curvature(r: np.ndarray, phi: np.ndarray, delta: np.ndarray, options: GracefulOptions) -> np.ndarray:
    """Park and Kuipers' κ(r, φ, δ) (1/m); r > 0."""
    proportional = options.k_delta * (delta - np.arctan(-options.k_phi * phi))
    feedback = (1.0 + options.k_phi / (1.0 + (options.k_phi * phi) ** 2)) * np.sin(delta)
    return -(proportional + feedback) / r


def regular_velocity(r: np.ndarray, phi: np.ndarray, delta: np.ndarray, v_max: float, omega_max: float, options: GracefulOptions) -> np.ndarray:
    """Nav2's ``calculateRegularVelocity``: [ω, v] along κ, slowed by curvature and near the target."""
    kappa = curvature(np.maximum(r, 1e-9), phi, delta, options)
    v = v_max / (1.0 + options.beta * np.abs(kappa) ** options.lam)
    v = np.minimum(v_max * r / options.slowdown_radius, v)
    v = np.clip(v, min(options.v_linear_min, v_max), v_max)
    omega = np.clip(kappa * v, -omega_max, omega_max)
    v = np.where(kappa != 0.0, omega / np.where(kappa != 0.0, kappa, 1.0), v)
    return np.stack([omega, v], axis=1)


def rotate_to(angle: np.ndarray, omega_max: float, options: GracefulOptions) -> np.ndarray:
    """Nav2's ``rotateToTarget``: [ω, 0] turning toward ``angle`` (rad, robot frame)."""
    omega = options.rotation_scaling_factor * angle * omega_max
    omega = np.copysign(np.maximum(np.abs(omega), options.v_angular_min_in_place), omega)
    return np.stack([omega, np.zeros_like(omega)], axis=1)


class GracefulController:
    """States (n, 3) → actions (n, 2); remembers per test whether its initial rotation is done,
    whether its final rotation began and whether its goal was reached (``reset`` starts every
    test afresh)."""

    def __init__(self, input_type: InputType = InputType.U, params: DiffDriveParams = DEFAULT_PARAMS, options: GracefulOptions = GracefulOptions()) -> None:
        self.input_type, self.params, self.options = InputType.parse(input_type), params, options
        self.goal = GoalLatch(options.goal)
        self.rotating = self.final = np.zeros(0, dtype=bool)

    def reset(self) -> None:
        self.goal.reset()
        self.rotating = self.final = np.zeros(0, dtype=bool)

    def body_command(self, states: np.ndarray) -> np.ndarray:
        """[ω, v] of each test, before the input type's limits."""
        o, p = self.options, self.params
        if len(self.rotating) != len(states):
            self.rotating = np.full(len(states), o.initial_rotation)
            self.final = np.zeros(len(states), dtype=bool)
        r, phi, delta = egocentric(states, np.zeros(len(states)))
        far = r > o.max_lookahead
        # beyond the lookahead the motion target is the path's pose max_lookahead away, facing along
        # the path; within it the goal, facing along the line of sight with prefer_final_rotation
        phi = np.where(far | o.prefer_final_rotation, 0.0, phi)
        self.rotating &= np.abs(delta) >= o.initial_rotation_tolerance
        self.final |= r <= o.goal.xy
        command = regular_velocity(np.where(far, o.max_lookahead, r), phi, delta, p.v_max, p.omega_max, o)
        command = np.where(self.rotating[:, None], rotate_to(-delta, p.omega_max, o), command)
        command = np.where(self.final[:, None], rotate_to(wrap_angle(-states[:, 0]), p.omega_max, o), command)
        return np.where(self.goal.update(states)[:, None], 0.0, command)

    def __call__(self, states: np.ndarray) -> np.ndarray:
        return saturate(self.body_command(np.asarray(states, dtype=float)), self.input_type, self.params)
