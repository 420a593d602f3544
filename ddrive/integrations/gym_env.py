"""The Gymnasium environment ``ddrive/DiffDrive-v0``, built on the same pure functions as the batched one."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ddrive.errors import ConfigError, choice_error
from ddrive.sim.env import check_actions
from ddrive.sim.model import (
    DEFAULT_PARAMS,
    DiffDriveParams,
    InputType,
    distance,
    euler_step,
    heading_error,
    outside_world,
    sample_start_states,
    to_body,
    wrap_heading,
)
from ddrive.sim.rewards import in_goal, reward
from ddrive.sim.robot_options import RobotOptions

ENV_ID = "ddrive/DiffDrive-v0"


class DiffDriveEnv(gym.Env[np.ndarray, np.ndarray]):
    """A differential-drive robot that must park at the pose ``[θ, x, y] = [0, 0, 0]``.

    Kinematics: ``q_{n+1} = q_n + ΔT·G(q_n)·U_n`` with ``G(q) = [[1, 0], [0, cos θ], [0, sin θ]]``,
    ``ΔT = 0.005 s``, θ wrapped to ``[−π, π)``; wheel speeds map to ``U = J Ω`` with
    ``J = [[r/b, −r/b], [r/2, r/2]]``, ``r = 0.026 m``, ``b = 0.033 m``.

    ## Action space

    In the input type's own physical units. ``bounded`` (default): a ``Box`` over the limits,
    and actions outside it are clipped. ``paper``: an unbounded ``Box``, nothing is clipped.

    | input_type | index | action | unit | bounded limit |
    |---|---|---|---|---|
    | ``"U"`` | 0 | ω, yaw rate | rad/s | ±π |
    | ``"U"`` | 1 | v, forward speed | m/s | ±1 |
    | ``"Omega"`` | 0 | ω_R, right wheel speed | rad/s | ±1/r ≈ ±38.5 |
    | ``"Omega"`` | 1 | ω_L, left wheel speed | rad/s | ±1/r ≈ ±38.5 |

    ``normalize_actions=True`` (bounded only) gives a ``Box(−1, 1)`` action space instead, scaled
    to the limits inside: what generic agents and both environment checkers expect.

    ## Observation space

    | index | observation | unit | range |
    |---|---|---|---|
    | 0 | θ, orientation | rad | [−π, π) |
    | 1 | x, position | m | the world, \\|x\\| < 2.5, and at most one step beyond it when the episode ends there |
    | 2 | y, position | m | the same for y |

    float32. The environment integrates in float64 internally. The bound on x and y is
    2.5 m plus the farthest one step of ΔT can go at the action limits (2.505 m by default);
    with ``profile="paper"`` actions are unbounded and so are x and y.

    ## Rewards

    ``r_n = −c_i(q_n, q_{n−1}) − c_out(q_n)``; ``c_out = 100`` on or beyond the world boundary.
    ``c_s = −100`` inside ``Q_s = {d ≤ d_s, |θ| ≤ α_s}``, with ``d_s = 0.05·δ`` m, ``α_s = 30°·δ``.

    | cost | definition |
    |---|---|
    | c1 | θ² + x² + y² + c_s |
    | c2 | 0.7·d + 0.3·θ² + c_s |
    | c3 | \\|θ\\| + 200·(\\|x\\| + \\|y\\|) + c_s |
    | c4 | x² + y² − 100 if d < d_s, else x² + y² |
    | c5 | −100 if d_n < d_s, else 100·(d_n − d_{n−1}) |
    | c6 | −100 if d_n < d_s; +1 if d_n ≥ d_{n−1}; −1 otherwise |
    | c7 | γ·d + (1 − γ)·θ² + c_s, γ = clip(d, 0, 1) |
    | c8 | −50 if d_n < d_s and α_n ≥ α_s; −100 if d_n < d_s and α_n < α_s; else 80·Δd + 20·Δα |

    ## Starting state

    θ uniform in ``[−π, π)``; the position at 1 m from the goal at a uniform bearing
    (``spawn="circle"``, the paper's), or uniform over the unit disc (``spawn="disk"``).
    ``reset(options={"state": [θ, x, y]})`` starts from a given state (finite numbers; a θ outside
    ``[−π, π)`` is wrapped into it).

    ## Episode end

    Terminated when the robot reaches or crosses ``|x| = 2.5`` or ``|y| = 2.5``;
    truncated after the robot's episode length, 800 steps of ΔT (a time limit, not a terminal
    state), which the environment applies itself (no ``TimeLimit`` wrapper is registered).

    ## Arguments

    ``input_type`` (``"U"``, ``"Omega"`` or ``"Ω"``; default ``"U"``), ``cost`` (``"c1"``…``"c8"``;
    ``"c8"``), ``delta`` (0.8, 1.0 or 1.2; 0.8), ``profile`` (``"bounded"`` or ``"paper"``;
    ``"bounded"``), ``spawn`` (``"circle"`` or ``"disk"``; ``"circle"``), ``params``
    (a ``DiffDriveParams``), ``render_mode`` (None or ``"rgb_array"``: a top-down drawing of the
    world, the goal region, the robot and its trail, ``RENDER_SIZE`` pixels square, uint8;
    ``render_fps`` is 1/ΔT, one frame per step), ``normalize_actions`` (False). The robot's
    options are checked once, into ``env.robot``: a ``ddrive.sim.robot_options.RobotOptions``, its
    ``spec`` (a ``RobotSpec``) and its ``params``.

    ``gym.make_vec("ddrive/DiffDrive-v0", num_envs=N)`` builds ``DiffDriveVectorEnv``, the batched
    NumPy environment the trainers use, with Gymnasium's same-step autoreset.

    ## A recipe's environment

    ``robot`` (a preset: ``"paper"`` or ``"turtlebot3-burger"``) picks the robot. The options of a
    recipe's robot make the environment the one ddrive trains that recipe in
    (``ddrive.learn.recipe_env``), built from the same ``TrainConfig`` and perturbation objects:
    ``recipe`` (e.g. ``"recommended"``: its latency, last actions, control period and reward scale;
    the learner's switches are left to the learner), and each on its own, overriding the recipe:
    ``action_repeat`` (an action is held for N steps of ΔT: one ``step`` is one control period, its
    rewards summed), ``reward_scale``, ``latency`` (seconds from an observation to the wheels, one
    number or a ``(min, max)`` pair drawn per episode; or ``latency_min``/``latency_max``),
    ``last_actions`` (the observation also holds the last N actions, each over its limit, newest
    first, zeros at an episode's start), ``obs_noise_xy``/``obs_noise_theta`` (σ of Gaussian noise on
    what is observed), ``wheel_radius_spread``/``half_track_spread`` (each episode's true wheel
    radius and half-track off the nominal by up to this fraction) and
    ``spawn_radius_min``/``spawn_radius_max`` (each episode's start radius). Episodes, latencies,
    wheels and noise of ``reset(seed=s)`` are those of a ddrive run of seed ``s``.

    ## Info

    ``d`` and ``alpha`` (distance and \\|θ\\| of the new state), ``in_goal`` (it is in ``Q_s``),
    ``is_success`` (the same: SB3's name, read at an episode's end), ``omega_v`` (the applied action
    as ``[ω, v]``); with a recipe's options, ``executed`` (the ``[ω, v]`` the wheels moved with at the
    period's end: under latency, an earlier command) and ``steps`` (the episode's steps of ΔT so far).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": round(1 / DEFAULT_PARAMS.dt)}

    def __init__(
        self,
        input_type: str = "U",
        cost: str = "c8",
        delta: float = 0.8,
        profile: str = "bounded",
        spawn: str = "circle",
        params: DiffDriveParams = DEFAULT_PARAMS,
        render_mode: str | None = None,
        normalize_actions: bool = False,
        robot: str = "paper",
        **recipe_options: Any,
    ) -> None:
        params = preset_params(robot, params)
        self.robot = RobotOptions.parse(params, input_type=input_type, cost=cost, delta=delta, profile=profile, spawn=spawn)
        self.params = params
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise choice_error("render mode", render_mode, [None, *self.metadata["render_modes"]])
        self.render_mode = render_mode
        self._limits = self.robot.limits
        self._action_scale, self.action_space, self.observation_space = robot_spaces(self.robot, normalize_actions)
        self._state = np.zeros(3)
        self._steps = 0
        self._trail: list[tuple[float, float]] = []
        self.recipe = recipe_robot_config(self.robot, robot, recipe_options)
        """The ``TrainConfig`` of a recipe's environment (its seed set at each seeded reset), or None: the plain robot."""
        self._robots: Any = None
        self._ended = False
        if self.recipe is not None:
            self.observation_space = recipe_observation_space(self.robot, self.recipe)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        given = None
        if options and "state" in options:
            state = np.asarray(options["state"], dtype=float)
            if state.shape != (3,) or not np.isfinite(state).all():
                raise ConfigError(f"options['state'] must be 3 finite numbers [θ, x, y], got {options['state']!r}")
            given = wrap_heading(state)  # a θ in [−π, π) keeps its bits
        if self.recipe is not None:
            observation = self._reset_recipe(seed, given)
        else:
            self._state = given if given is not None else sample_start_states(self.np_random, 1, self.robot.spec.spawn, self.params)[0]
            observation = self._observation()
        self._steps = 0
        self._trail = [(float(self._state[1]), float(self._state[2]))]
        return observation, self._info(np.zeros(2))

    def _reset_recipe(self, seed: int | None, given: np.ndarray | None) -> np.ndarray:
        """A recipe's robot: a seed (or the first reset) starts its episodes of that seed afresh;
        otherwise the next episode, which an ended one has begun already."""
        from dataclasses import replace

        from ddrive.learn.recipe_env import RecipeRobots

        states = None if given is None else given[None]
        if seed is not None or self._robots is None:
            chosen = int(np.random.SeedSequence().generate_state(1)[0]) if seed is None else int(seed)
            self._robots = RecipeRobots([replace(self.recipe, seed=chosen)])
            observation = self._robots.reset(states)
        elif self._ended:
            observation = self._robots.observe() if states is None else self._robots.place(states)
        else:
            observation = self._robots.restart(np.array([0]), states)
        self._ended = False
        self._state = self._robots.env.state[0].copy()
        return observation[0].astype(np.float32)

    def _step_recipe(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._robots is None:
            raise ConfigError("call reset() before step()")
        step = self._robots.step(np.reshape(action, (1, 2)))
        out = step.out
        self._state = out.final_state[0].copy()
        self._steps = int(out.episode_step[0])
        self._trail.append((float(self._state[1]), float(self._state[2])))
        self._ended = bool(out.terminated[0] or out.truncated[0])
        info = self._info(out.omega_v[0]) | {"executed": np.asarray(out.executed[0], dtype=float), "steps": int(out.episode_step[0])}
        return step.observation[0].astype(np.float32), float(step.reward[0]), bool(out.terminated[0]), bool(out.truncated[0]), info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One step of ΔT. ``action``: real finite numbers of the action space's shape, (2,); anything
        else (another shape, complex numbers, NaN) is a ConfigError (a ValueError)."""
        action = real_actions(action, self.action_space.shape or (2,), "action")
        if self.recipe is not None:
            return self._step_recipe(check_actions(np.reshape(action, (1, 2)), 1)[0] * self._action_scale)
        commanded = check_actions(np.reshape(action, (1, 2)), 1)[0] * self._action_scale
        applied = np.clip(commanded, -self._limits, self._limits)
        omega_v = to_body(applied, self.robot.spec.input_type, self.params)
        previous = self._state
        self._state = euler_step(previous, omega_v, self.params.dt)
        self._steps += 1
        self._trail.append((float(self._state[1]), float(self._state[2])))
        r = float(reward(self.robot.spec.cost, self._state, previous, self.robot.spec.delta, self.params))
        terminated = bool(outside_world(self._state, self.params))
        truncated = not terminated and self._steps >= self.params.max_episode_steps
        return self._observation(), r, terminated, truncated, self._info(omega_v)

    def render(self) -> np.ndarray | None:
        """The top-down drawing (``render_mode="rgb_array"``), or None without a render mode."""
        if self.render_mode is None:
            return None
        from ddrive.sim.render import draw

        return draw(self._state, np.array(self._trail), self.robot.spec.delta, self.params)

    @property
    def state(self) -> np.ndarray:
        """The current state [θ, x, y] in float64."""
        return self._state.copy()

    def _observation(self) -> np.ndarray:
        return self._state.astype(np.float32)

    def _info(self, omega_v: np.ndarray) -> dict[str, Any]:
        reached = bool(in_goal(self._state, self.robot.spec.delta))
        return {
            "d": float(distance(self._state)),
            "alpha": float(heading_error(self._state)),
            "in_goal": reached,
            "is_success": reached,  # SB3's and RL Zoo's name: read at an episode's end, it is the paper's success
            "omega_v": np.asarray(omega_v, dtype=float),
        }


def real_actions(actions: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
    """``actions`` as an array of exactly ``shape`` of real, finite numbers (integers or floats, as
    given), or a ConfigError: no reshaping, no complex numbers, nothing that is not a number."""
    array = np.asarray(actions)
    if array.dtype.kind not in "iuf":
        raise ConfigError(f"{what} must be real numbers (integers or floats), got an array of dtype {array.dtype}")
    if array.shape != tuple(shape):
        raise ConfigError(f"{what} must have shape {tuple(shape)}, got {array.shape}")
    finite = np.isfinite(array)
    if not finite.all():
        where = tuple(int(i) for i in np.argwhere(~finite)[0])
        raise ConfigError(f"{what} {float(array[where])!r} at {where} is not a finite number; allowed: finite values")
    return array


def action_scale(limits: np.ndarray, normalize: bool) -> np.ndarray:
    """What an action is multiplied by before it is clipped: 1, or the limits when normalised."""
    if not normalize:
        return np.ones(2)
    if not np.isfinite(limits).all():
        raise ConfigError("normalize_actions needs bounded actions: the paper profile has no limits to scale [−1, 1] to")
    return limits


def action_space(limits: np.ndarray, normalize: bool) -> spaces.Box:
    """The physical limits, or [−1, 1]² when normalised (scaled to the limits inside)."""
    if normalize:
        action_scale(limits, normalize)
        return spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    return spaces.Box(-limits.astype(np.float32), limits.astype(np.float32), dtype=np.float32)


def observation_space(robot: RobotOptions) -> spaces.Box:
    """θ in [−π, π]; x and y within the world and the farthest one step can go past its edge."""
    limits, params = robot.limits, robot.params
    speed = limits[1] if robot.spec.input_type is InputType.U else params.wheel_radius * limits[0]
    reach = params.dt * speed if np.isfinite(speed) else np.inf
    high = np.array([np.float32(np.pi), params.x_max + reach, params.y_max + reach], dtype=np.float32)
    return spaces.Box(-high, high, dtype=np.float32)


def robot_spaces(robot: RobotOptions, normalize: bool) -> tuple[np.ndarray, spaces.Box, spaces.Box]:
    """One robot's action scale (``action_scale``), action space and observation space."""
    limits = robot.limits
    return action_scale(limits, normalize), action_space(limits, normalize), observation_space(robot)


def preset_params(robot: str, params: DiffDriveParams) -> DiffDriveParams:
    """The parameters of robot preset ``robot`` (``ddrive.sim.model.ROBOT_PRESETS``), or ``params``
    for ``"paper"`` (any custom robot); a named preset with other parameters is a ConfigError."""
    from ddrive.sim.model import ROBOT_PRESETS

    if robot not in ROBOT_PRESETS:
        raise choice_error("robot", robot, ROBOT_PRESETS)
    if robot == "paper":
        return params
    if params not in (DEFAULT_PARAMS, ROBOT_PRESETS[robot]):
        raise ConfigError(f"robot parameters differ from the {robot} preset's; give the preset or the parameters, not both")
    return ROBOT_PRESETS[robot]


def recipe_robot_config(robot: RobotOptions, preset: str, options: dict[str, Any]) -> Any:
    """The ``TrainConfig`` of a recipe's environment (``ddrive.learn.recipe_env``) if any of its
    options is given, else None (the plain robot, as before those options existed)."""
    if not options:
        return None
    from ddrive.learn.recipe_env import recipe_config, recipe_options_given

    if not recipe_options_given(options):
        recipe_config({}, options)  # unknown names are refused
        return None
    s = robot.spec
    base = {"input_type": s.input_type, "cost": s.cost, "delta": s.delta, "profile": s.profile, "spawn": s.spawn, "params": robot.params}
    return recipe_config(base, options | {"robot": preset})


def recipe_observation_space(robot: RobotOptions, config: Any) -> spaces.Box:
    """The plain observation space, wider by the observation noise (8 σ) and a faster true wheel
    (the wheel-radius spread), then the last actions over their limits: [−1, 1] each (unbounded
    for the paper profile)."""
    plain = observation_space(robot)
    reach = (plain.high.astype(np.float64) - np.array([np.pi, robot.params.x_max, robot.params.y_max])) * (1 + config.wheel_radius_spread)
    high = np.array([np.pi, robot.params.x_max, robot.params.y_max]) + reach + 8 * np.array([config.obs_noise_theta, config.obs_noise_xy, config.obs_noise_xy])
    last = np.full(2 * config.last_actions, 1.0 if np.isfinite(robot.limits).all() else np.inf)
    high = np.concatenate([high, last]).astype(np.float32)
    return spaces.Box(-high, high, dtype=np.float32)


def register_envs() -> None:
    """Register ``ddrive/DiffDrive-v0`` with Gymnasium (idempotent), with its vector entry point
    (``ddrive.integrations.gym_vector.DiffDriveVectorEnv``). No ``TimeLimit`` is registered: the environment
    truncates at its robot's episode length itself (800 steps of ΔT on the paper's robot, 3,000 on
    the burger, in as many control periods as ``action_repeat`` makes of them)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point="ddrive.integrations.gym_env:DiffDriveEnv", vector_entry_point="ddrive.integrations.gym_vector:DiffDriveVectorEnv")


register_envs()
