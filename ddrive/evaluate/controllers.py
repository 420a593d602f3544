"""Classical reference controllers, behind the same interface as a trained actor.

``aicardi`` is the polar-coordinate Lyapunov law of Aicardi, Casalino, Bicchi and Balestrino,
"Closed loop steering of unicycle-like vehicles via Lyapunov techniques" (IEEE Robotics &
Automation Magazine, 1995). With ``e`` the distance to the goal, ``α`` the angle between the
heading and the direction to the goal, and ``ψ`` the angle of that direction in the goal
frame:

    ė = −v·cos α,   α̇ = −ω + v·sin α / e,   ψ̇ = v·sin α / e
    v = γ·e·cos α,   ω = k·α + γ·(cos α · sin α / α)·(α + h·ψ)

makes ``V = ½(e² + α² + h·ψ²)`` decrease to 0, so the robot parks at the origin with θ = ψ − α = 0.
The command is saturated to the action limits without changing its curvature ω/v.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ddrive.errors import choice_error
from ddrive.sim.model import DEFAULT_PARAMS, DiffDriveParams, InputType, body_to_wheels, wrap_angle


@dataclass(frozen=True)
class AicardiGains:
    gamma: float = 3.0
    k: float = 6.0
    h: float = 1.0


class AicardiController:
    """States (n, 3) → actions (n, 2) in the input type's units, within the action limits."""

    def __init__(self, input_type: InputType = InputType.U, params: DiffDriveParams = DEFAULT_PARAMS, gains: AicardiGains = AicardiGains()) -> None:
        self.input_type = InputType.parse(input_type)
        self.params = params
        self.gains = gains

    def body_command(self, states: np.ndarray) -> np.ndarray:
        """The unsaturated [ω, v]."""
        theta, x, y = states[:, 0], states[:, 1], states[:, 2]
        e = np.hypot(x, y)
        direction = np.arctan2(-y, -x)  # from the robot to the goal
        at_goal = e < 1e-12
        alpha = np.where(at_goal, 0.0, wrap_angle(direction - theta))
        psi = np.where(at_goal, -theta, direction)  # θ = direction − α, so θ → 0 as α, ψ → 0
        g = self.gains
        sinc = np.sinc(alpha / np.pi)  # sin α / α
        v = g.gamma * e * np.cos(alpha)
        omega = g.k * alpha + g.gamma * np.cos(alpha) * sinc * (alpha + g.h * psi)
        return np.stack([omega, v], axis=1)

    def __call__(self, states: np.ndarray) -> np.ndarray:
        command = self.body_command(np.asarray(states, dtype=float))
        if self.input_type is InputType.U:
            limits = self.params.action_limits(InputType.U)
            scale = np.max(np.abs(command) / limits, axis=1, keepdims=True)
            return command / np.maximum(scale, 1.0)
        wheels = body_to_wheels(command, self.params)
        limits = self.params.action_limits(InputType.OMEGA)
        scale = np.max(np.abs(wheels) / limits, axis=1, keepdims=True)
        return wheels / np.maximum(scale, 1.0)


CONTROLLERS = {"aicardi": AicardiController}


def make_controller(name: str, input_type: InputType, params: DiffDriveParams = DEFAULT_PARAMS):
    """A reference controller by name."""
    if name not in CONTROLLERS:
        raise choice_error("controller", name, list(CONTROLLERS))
    return CONTROLLERS[name](input_type, params)
