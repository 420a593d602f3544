"""The differential-drive robot: parameters, input conversion, Euler step, spawning, world bounds.

Pure NumPy functions over arrays whose last axis holds a state ``q = [θ, x, y]`` (3 values)
or an input (2 values). Every function works on one state or on a batch. SPEC §1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from ddrive.errors import ConfigError, choice_error


class InputType(StrEnum):
    """The two control inputs of the robot."""

    U = "U"  # [ω, v]: yaw rate (rad/s) and forward speed (m/s)
    OMEGA = "Omega"  # [ω_R, ω_L]: right and left wheel speeds (rad/s)

    @classmethod
    def parse(cls, value: str | InputType) -> InputType:
        """Accept ``U``, ``Omega``, ``omega`` or ``Ω``."""
        if isinstance(value, InputType):
            return value
        text = str(value).strip()
        aliases = {"u": cls.U, "omega": cls.OMEGA, "ω": cls.OMEGA}
        if text.lower() in aliases:
            return aliases[text.lower()]
        raise choice_error("input type", value, ["U", "Omega", "Ω"])

    @property
    def action_names(self) -> tuple[str, str]:
        return ("omega", "v") if self is InputType.U else ("omega_R", "omega_L")

    @property
    def action_units(self) -> tuple[str, str]:
        return ("rad/s", "m/s") if self is InputType.U else ("rad/s", "rad/s")


class Spawn(StrEnum):
    """Where start positions are drawn. SPEC §1 Decision: ``circle`` is the paper's."""

    CIRCLE = "circle"  # at distance 1 m from the goal, uniform bearing
    DISK = "disk"  # uniform over the unit disc

    @classmethod
    def parse(cls, value: str | Spawn) -> Spawn:
        try:
            return cls(value)
        except ValueError:
            raise choice_error("spawn", value, [s.value for s in cls]) from None


MAX_EPISODE_STEPS = 1_000_000
"""An hour and a half of 5 ms steps: far beyond any parking episode, and what a rollout's arrays can hold."""


@dataclass(frozen=True)
class DiffDriveParams:
    """Physical and episode parameters (Mini Tracker MTV3, SPEC §1 and §3)."""

    wheel_radius: float = 0.026
    """r, the wheel radius (m)."""
    half_track: float = 0.033
    """b, half the platform width 2b = 0.066 m (m)."""
    dt: float = 0.005
    """ΔT, the Euler step (s)."""
    x_max: float = 2.5
    """Half the world's width: the world is |x| ≤ x_max (m)."""
    y_max: float = 2.5
    """Half the world's height: the world is |y| ≤ y_max (m)."""
    max_episode_steps: int = 800
    """Steps before an episode is truncated (time limit, not terminal)."""
    spawn_radius: float = 1.0
    """Radius of the start circle (m)."""
    v_max: float = 1.0
    """Bounded profile: |v| ≤ v_max (m/s)."""
    omega_max: float = math.pi
    """Bounded profile: |ω| ≤ omega_max (rad/s)."""
    wheel_speed_max: float | None = None
    """Bounded profile: |ω_R|, |ω_L| ≤ this (rad/s); None means 1/r."""

    def __post_init__(self) -> None:
        for name in ("wheel_radius", "half_track", "dt", "x_max", "y_max", "spawn_radius", "v_max", "omega_max"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a finite number > 0, got {value!r}")
        if isinstance(self.max_episode_steps, bool) or not isinstance(self.max_episode_steps, int) or not 1 <= self.max_episode_steps <= MAX_EPISODE_STEPS:
            raise ConfigError(f"max_episode_steps must be a whole number from 1 to {MAX_EPISODE_STEPS}, got {self.max_episode_steps!r}")
        if self.wheel_speed_max is not None and not (math.isfinite(self.wheel_speed_max) and self.wheel_speed_max > 0):
            raise ConfigError(f"wheel_speed_max must be a finite number > 0, got {self.wheel_speed_max!r}")

    def action_limits(self, input_type: InputType) -> np.ndarray:
        """The symmetric bound of each action component in its own units, shape (2,)."""
        if InputType.parse(input_type) is InputType.U:
            return np.array([self.omega_max, self.v_max])
        wheel = self.wheel_speed_max if self.wheel_speed_max is not None else 1.0 / self.wheel_radius
        return np.array([wheel, wheel])


DEFAULT_PARAMS = DiffDriveParams()

TURTLEBOT3_BURGER = DiffDriveParams(
    wheel_radius=0.033, half_track=0.160, v_max=0.22, omega_max=2.84, wheel_speed_max=0.22 / 0.033, max_episode_steps=3000,
)
"""ROBOTIS TurtleBot3 Burger: wheel radius 0.033 m, wheel separation 0.160 m, |v| ≤ 0.22 m/s,
|ω| ≤ 2.84 rad/s, so each wheel turns at most 0.22/0.033 = 6.67 rad/s. ddrive's J is the paper's
as printed, ω = r/b·(ω_R − ω_L): the yaw rate of a robot whose wheels are b apart, so b is the
Burger's wheel separation, 0.160 m, which gives its true yaw rate (6.67 rad/s on opposite wheels:
2.75 rad/s). At 0.22 m/s the 1 m from the start circle alone takes 4.5 s, more than the paper's
800 steps of 5 ms; episodes last 3,000 steps (15 s) instead, and the start circle stays at 1 m."""

ROBOT_PRESETS: dict[str, DiffDriveParams] = {"paper": DEFAULT_PARAMS, "turtlebot3-burger": TURTLEBOT3_BURGER}
"""The robots ``--robot`` names: the paper's Mini Tracker (the default) and the TurtleBot3 Burger."""


def wheels_to_body(omega_wheels: np.ndarray, params: DiffDriveParams = DEFAULT_PARAMS) -> np.ndarray:
    """U = J Ω: ``[ω_R, ω_L]`` → ``[ω, v]`` with J = [[r/b, −r/b], [r/2, r/2]] as printed."""
    omega_wheels = np.asarray(omega_wheels, dtype=float)
    r, b = params.wheel_radius, params.half_track
    right, left = omega_wheels[..., 0], omega_wheels[..., 1]
    return np.stack([r / b * (right - left), r / 2 * (right + left)], axis=-1)


def body_to_wheels(u: np.ndarray, params: DiffDriveParams = DEFAULT_PARAMS) -> np.ndarray:
    """Ω = J⁻¹ U: ``[ω, v]`` → ``[ω_R, ω_L]``."""
    u = np.asarray(u, dtype=float)
    r, b = params.wheel_radius, params.half_track
    omega, v = u[..., 0], u[..., 1]
    return np.stack([(omega * b + 2 * v) / (2 * r), (2 * v - omega * b) / (2 * r)], axis=-1)


def to_body(action: np.ndarray, input_type: InputType, params: DiffDriveParams = DEFAULT_PARAMS) -> np.ndarray:
    """An action of either input type as ``[ω, v]``."""
    if InputType.parse(input_type) is InputType.OMEGA:
        return wheels_to_body(action, params)
    return np.asarray(action, dtype=float)


HUGE_HEADING = 2.0**53
"""Beyond this |θ| a float64 holds no fraction: θ + π, and so the wrap's ``mod``, is off by up to
π. ``wrap_angle`` wraps such headings another way."""


def wrap_angle(theta: np.ndarray) -> np.ndarray:
    """θ wrapped to [−π, π), for any finite θ.

    Up to ``HUGE_HEADING`` (every heading the dynamics or a start produce) it is
    ``mod(θ + π, 2π) − π``, the same bits as always. Beyond, where θ + π rounds, a heading is
    wrapped as the direction it names, ``atan2(sin θ, cos θ)``: sin and cos reduce their argument
    exactly (by π's true value, not its double), as the Euler step's own cos θ and sin θ do, so
    the wrapped heading points where the robot moves. NaN and ±inf give NaN.
    """
    theta = np.asarray(theta)
    wrapped = np.mod(theta + np.pi, 2 * np.pi) - np.pi
    # mod of a tiny negative number rounds up to 2π; fold that back into the interval.
    wrapped = np.where(wrapped >= np.pi, wrapped - 2 * np.pi, wrapped)
    if not np.fmax.reduce(np.abs(theta), axis=None, initial=0.0) > HUGE_HEADING:  # the step's path: one reduction (NaN ignored)
        return wrapped
    huge = np.abs(theta) > HUGE_HEADING
    with np.errstate(invalid="ignore"):  # ±inf: NaN, as mod gives
        direction = np.arctan2(np.sin(theta), np.cos(theta))
    direction = np.where(direction >= np.pi, direction - 2 * np.pi, direction)  # atan2 may give π itself
    return np.where(huge, direction, wrapped)


def wrap_heading(states: np.ndarray) -> np.ndarray:
    """States (..., 3) with every θ outside [−π, π) wrapped into it (``wrap_angle``); a θ already in
    it keeps its bits (the wrap's own arithmetic would round it). For start states given by hand."""
    states = np.array(states, dtype=float)
    theta = states[..., 0]
    outside = (theta < -np.pi) | (theta >= np.pi)
    if outside.any():
        states[..., 0] = np.where(outside, wrap_angle(theta), theta)
    return states


def euler_step(q: np.ndarray, u: np.ndarray, dt: float = DEFAULT_PARAMS.dt) -> np.ndarray:
    """One forward-Euler step q_{n+1} = q_n + ΔT·G(q_n)·U_n, then θ wrapped to [−π, π).

    ``u`` is ``[ω, v]``; G(q) = [[1, 0], [0, cos θ], [0, sin θ]].
    """
    q = np.asarray(q, dtype=float)
    u = np.asarray(u, dtype=float)
    theta, x, y = q[..., 0], q[..., 1], q[..., 2]
    omega, v = u[..., 0], u[..., 1]
    return np.stack(
        [wrap_angle(theta + dt * omega), x + dt * np.cos(theta) * v, y + dt * np.sin(theta) * v],
        axis=-1,
    )


def outside_world(q: np.ndarray, params: DiffDriveParams = DEFAULT_PARAMS) -> np.ndarray:
    """True where q is on or beyond the boundary of Q_max = {|x| ≤ x_max, |y| ≤ y_max}."""
    q = np.asarray(q, dtype=float)
    return (np.abs(q[..., 1]) >= params.x_max) | (np.abs(q[..., 2]) >= params.y_max)


def distance(q: np.ndarray) -> np.ndarray:
    """d(q) = sqrt(x² + y²)."""
    q = np.asarray(q, dtype=float)
    return np.hypot(q[..., 1], q[..., 2])


def heading_error(q: np.ndarray) -> np.ndarray:
    """α(q) = |θ|."""
    return np.abs(np.asarray(q, dtype=float)[..., 0])


def start_states_from_uniforms(
    uniforms: np.ndarray, spawn: Spawn = Spawn.CIRCLE, params: DiffDriveParams = DEFAULT_PARAMS
) -> np.ndarray:
    """Map uniforms in [0, 1) of shape (..., 3) to start states (..., 3).

    θ is uniform in [−π, π); the bearing is uniform; the radius is ``spawn_radius`` on the
    circle, or ``spawn_radius·sqrt(u)`` (uniform area) on the disk.
    """
    uniforms = np.asarray(uniforms, dtype=float)
    theta = -np.pi + 2 * np.pi * uniforms[..., 0]
    bearing = 2 * np.pi * uniforms[..., 1]
    radius = np.full_like(bearing, params.spawn_radius) if Spawn.parse(spawn) is Spawn.CIRCLE else params.spawn_radius * np.sqrt(uniforms[..., 2])
    return np.stack([theta, radius * np.cos(bearing), radius * np.sin(bearing)], axis=-1)


def sample_start_states(
    rng: np.random.Generator, n: int, spawn: Spawn = Spawn.CIRCLE, params: DiffDriveParams = DEFAULT_PARAMS
) -> np.ndarray:
    """Draw ``n`` start states (n, 3) from ``rng``."""
    return start_states_from_uniforms(rng.random((n, 3)), spawn, params)


class Profile(StrEnum):
    """How actions are bounded. SPEC §3 Decision."""

    BOUNDED = "bounded"  # actions clipped to the limits; the actor ends in a scaled tanh
    PAPER = "paper"  # actions unbounded; the actor ends linear

    @classmethod
    def parse(cls, value: str | Profile) -> Profile:
        try:
            return cls(value)
        except ValueError:
            raise choice_error("profile", value, [p.value for p in cls]) from None


def effective_limits(input_type: InputType, profile: Profile, params: DiffDriveParams = DEFAULT_PARAMS) -> np.ndarray:
    """The action bound that is enforced: the limits for ``bounded``, infinity for ``paper``."""
    if Profile.parse(profile) is Profile.PAPER:
        return np.array([np.inf, np.inf])
    return params.action_limits(input_type)
