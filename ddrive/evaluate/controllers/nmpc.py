"""``nmpc``: nonlinear model-predictive control with CasADi and IPOPT, one problem per test.

Every decision, for each test, it solves

    min  Σ_{k=1..N} [ q_p·d_k² + q_θ·(1 − cos θ_k) ] + Σ_{k=0..N−1} r·((ω_k/ω_max)² + (v_k/v_max)²)
         + P_p·d_N² + P_θ·(1 − cos θ_N),      d_k² = (x_k² + y_k²) / v_max²
    s.t. q_{k+1} = q_k + T·[ω_k, v_k cos θ_k, v_k sin θ_k]   (the forward-Euler kinematics, T = ``period``)
         |ω_k| ≤ ω_max, |v_k| ≤ v_max, and for Ω |ω_R|, |ω_L| ≤ the wheel limit (linear in ω, v)

(distances in seconds at full speed, so that one set of weights suits a slow robot and a fast
one) by single shooting (the controls are the only variables, 2N of them), starting from the observed
state, or with ``latency`` > 0 from the state predicted at the moment the command will reach the
wheels, through the commands already sent (the robot's own Euler steps of ΔT). The solver is
IPOPT (CasADi's ``nlpsol``, exact Hessian, ``tol`` and ``max_iter`` as options, ``acceptable_tol``
10× ``tol``), warm-started from the last solution shifted by one step; all tests of a batch are
solved by one ``Function.map`` over CasADi's threads. The first control is applied and held for
``period``. Nav2's goal checker stops the robot at the goal (``shared.GoalLatch``).

CasADi is an optional dependency (``pip install 'ddrive[mpc]'``); without it, asking for ``nmpc``
is a clear error.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ddrive.errors import ConfigError
from ddrive.evaluate.controllers.shared import GoalLatch, GoalTolerance, check_positive, decision_steps
from ddrive.sim.model import DEFAULT_PARAMS, DiffDriveParams, InputType, body_to_wheels, euler_step

THREADS = 2
"""CasADi threads that solve a batch's problems (this project's machines have 2 cores)."""


REVISION = 1
"""Bumped whenever the commands change for the same options (see ``graceful.REVISION``)."""

@dataclass(frozen=True)
class NmpcOptions:
    """The problem and its solver."""

    period: float = 0.05
    """The decision period and the model's time step T (s)."""
    horizon: int = 20
    """N, the steps of the prediction: 1 s at the default period; at most 200."""
    position_weight: float = 1.0
    """q_p, the weight of the squared distance at each step (in seconds at v_max: 1/s²)."""
    heading_weight: float = 0.1
    """q_θ, the weight of 1 − cos θ at each step."""
    control_weight: float = 0.01
    """r, the weight of the squared controls, each as a fraction of its limit."""
    terminal_position_weight: float = 10.0
    """P_p, the weight of the last state's squared distance (1/s², as q_p)."""
    terminal_heading_weight: float = 1.0
    """P_θ, the weight of the last state's 1 − cos θ."""
    latency: float = 0.0
    """A known latency from the observation to the wheels (s, whole steps of ΔT, at most 1 s), predicted through; 0: none."""
    tol: float = 1e-6
    """IPOPT's convergence tolerance."""
    max_iter: int = 100
    """IPOPT's iteration limit per solve, at most 10,000."""
    goal: GoalTolerance = field(default_factory=GoalTolerance)
    """Where the goal checker stops the robot."""

    def __post_init__(self) -> None:
        check_positive(self, ("period", "tol"), ("position_weight", "heading_weight", "control_weight", "terminal_position_weight", "terminal_heading_weight", "latency"))
        if self.latency > 1.0:
            raise ConfigError(f"latency must be at most 1 s, got {self.latency!r}")
        for name, most in (("horizon", 200), ("max_iter", 10_000)):
            if not 1 <= getattr(self, name) <= most:
                raise ConfigError(f"{name} must be from 1 to {most:,}, got {getattr(self, name)!r}")


def require() -> Any:
    """The ``casadi`` module, or a ConfigError that says how to install it."""
    try:
        import casadi
    except ImportError:
        raise ConfigError("the nmpc controller needs CasADi: pip install 'ddrive[mpc]'") from None
    return casadi


def build_solver(input_type: InputType, params: DiffDriveParams, options: NmpcOptions) -> tuple[Any, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The IPOPT solver of one test's problem (parameter: the start state [θ, x, y]) and its
    bounds: (solver, lbx, ubx, lbg, ubg)."""
    ca = require()
    o = options
    n = o.horizon
    controls = ca.SX.sym("u", 2, n)
    start = ca.SX.sym("q0", 3)
    theta, x, y = start[0], start[1], start[2]
    omega_max, v_max = float(params.omega_max), float(params.v_max)
    cost = 0
    for k in range(n):
        omega, v = controls[0, k], controls[1, k]
        cost += o.control_weight * ((omega / omega_max) ** 2 + (v / v_max) ** 2)
        theta, x, y = theta + o.period * omega, x + o.period * v * ca.cos(theta), y + o.period * v * ca.sin(theta)
        cost += o.position_weight * (x**2 + y**2) / v_max**2 + o.heading_weight * (1 - ca.cos(theta))
    cost += o.terminal_position_weight * (x**2 + y**2) / v_max**2 + o.terminal_heading_weight * (1 - ca.cos(theta))
    lbx = np.tile([-omega_max, -v_max], n)
    ubx = -lbx
    constraints, lbg, ubg = [], np.zeros(0), np.zeros(0)
    if input_type is InputType.OMEGA:
        r, b = params.wheel_radius, params.half_track
        wheel = float(params.action_limits(InputType.OMEGA)[0])
        for k in range(n):
            omega, v = controls[0, k], controls[1, k]
            constraints += [(omega * b + 2 * v) / (2 * r), (2 * v - omega * b) / (2 * r)]
        lbg, ubg = np.full(2 * n, -wheel), np.full(2 * n, wheel)
    problem = {"x": ca.vec(controls), "p": start, "f": cost, "g": ca.vertcat(*constraints)}
    settings = {
        "print_time": False,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.tol": o.tol,
        "ipopt.acceptable_tol": 10 * o.tol,
        "ipopt.max_iter": o.max_iter,
    }
    return ca.nlpsol("nmpc", "ipopt", problem, settings), lbx, ubx, lbg, ubg


class NmpcController:
    """States (n, 3) → actions (n, 2): one warm-started IPOPT solve per test per call; keeps each
    test's last solution and the commands in flight (for ``latency``) until ``reset``."""

    def __init__(self, input_type: InputType = InputType.U, params: DiffDriveParams = DEFAULT_PARAMS, options: NmpcOptions = NmpcOptions()) -> None:
        self.input_type, self.params, self.options = InputType.parse(input_type), params, options
        self.solver, self.lbx, self.ubx, self.lbg, self.ubg = build_solver(self.input_type, params, options)
        self.repeat = decision_steps(options.period, params)
        self.delay = decision_steps(options.latency, params, "latency") if options.latency > 0 else 0
        self.goal = GoalLatch(options.goal)
        self.batches: dict[int, Any] = {}
        self.reset()

    def reset(self) -> None:
        self.goal.reset()
        self.guess = np.zeros((0, 2 * self.options.horizon))
        self.sent: list[np.ndarray] = []

    def predicted(self, states: np.ndarray) -> np.ndarray:
        """Where each robot will be when this decision's command reaches its wheels: ``delay`` ΔT
        steps on, moved by the commands already sent (at rest before the first arrives)."""
        decision = len(self.sent)
        q = states
        for s in range(self.delay):
            step = decision * self.repeat + s - self.delay  # the ΔT step whose command is in effect
            command = self.sent[step // self.repeat] if step >= 0 else np.zeros_like(states[:, :2])
            q = euler_step(q, command, self.params.dt)
        return q

    def solve(self, starts: np.ndarray) -> np.ndarray:
        """Every test's optimal controls (n, 2N) from ``starts`` (n, 3)."""
        n = len(starts)
        if n not in self.batches:
            self.batches[n] = self.solver.map(n, "thread", THREADS)
        batch = self.batches[n]
        solution = batch(
            x0=self.guess.T, p=starts.T, lbx=np.tile(self.lbx[:, None], (1, n)), ubx=np.tile(self.ubx[:, None], (1, n)),
            lbg=np.tile(self.lbg[:, None], (1, n)), ubg=np.tile(self.ubg[:, None], (1, n)),
        )
        return np.clip(np.asarray(solution["x"]).T.reshape(n, -1), self.lbx, self.ubx)

    def __call__(self, states: np.ndarray) -> np.ndarray:
        states = np.asarray(states, dtype=float)
        if len(self.guess) != len(states):
            self.guess = np.zeros((len(states), 2 * self.options.horizon))
        controls = self.solve(self.predicted(states) if self.delay else states)
        self.guess = np.concatenate([controls[:, 2:], controls[:, -2:]], axis=1)
        command = np.where(self.goal.update(states)[:, None], 0.0, controls[:, :2])
        self.sent.append(command)
        if self.input_type is InputType.U:
            return command
        wheels = body_to_wheels(command, self.params)
        return np.clip(wheels, -self.params.action_limits(InputType.OMEGA), self.params.action_limits(InputType.OMEGA))
