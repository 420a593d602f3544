"""``aicardi``: the polar-coordinate Lyapunov law of Aicardi, Casalino, Bicchi and Balestrino,
"Closed loop steering of unicycle-like vehicles via Lyapunov techniques" (IEEE Robotics &
Automation Magazine, 1995). With ``e`` the distance to the goal, ``α`` the angle between the
heading and the direction to the goal, and ``ψ`` the angle of that direction in the goal
frame:

    ė = −v·cos α,   α̇ = −ω + v·sin α / e,   ψ̇ = v·sin α / e
    v = γ·e·cos α,   ω = k·α + γ·(cos α · sin α / α)·(α + h·ψ)

makes ``V = ½(e² + α² + h·ψ²)`` decrease to 0, so the robot parks at the origin with θ = ψ − α = 0.
The command is saturated to the action limits without changing its curvature ω/v
(``shared.saturate``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ddrive.evaluate.controllers.shared import check_positive, saturate
from ddrive.sim.model import DEFAULT_PARAMS, DiffDriveParams, InputType, wrap_angle

REVISION = 1
"""Bumped whenever the commands change for the same options (see ``graceful.REVISION``)."""

@dataclass(frozen=True)
class AicardiGains:
    """The law's gains, as ddrive has always used them."""

    gamma: float = 3.0
    """γ, the speed gain (1/s)."""
    k: float = 6.0
    """k, the heading gain (1/s)."""
    h: float = 1.0
    """h, the weight of the goal-frame angle ψ."""

    def __post_init__(self) -> None:
        check_positive(self, ("gamma", "k", "h"))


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
        return saturate(self.body_command(np.asarray(states, dtype=float)), self.input_type, self.params)
