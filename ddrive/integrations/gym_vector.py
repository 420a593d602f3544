"""``gym.make_vec("ddrive/DiffDrive-v0", num_envs=N)``: the batched NumPy environment as a Gymnasium VectorEnv.

``BatchedDiffDrive`` steps every robot in one NumPy call and resets a robot whose episode ended
in the same call, so the vector environment uses Gymnasium's same-step autoreset
(``AutoresetMode.SAME_STEP``): the observation returned for an ended robot is its new start,
its last observation is in ``info["final_obs"]`` (and its info in ``info["final_info"]``), with
the masks ``info["_final_obs"]`` and ``info["_final_info"]`` (https://farama.org/Vector-Autoreset-Mode).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ddrive.errors import ConfigError, choice_error
from ddrive.integrations.gym_env import preset_params, real_actions, recipe_observation_space, recipe_robot_config, robot_spaces
from ddrive.sim.env import BatchedDiffDrive
from ddrive.sim.model import DEFAULT_PARAMS, DiffDriveParams, distance, heading_error, wrap_heading
from ddrive.sim.robot_options import RobotOptions


class DiffDriveVectorEnv(VectorEnv):
    """``num_envs`` robots of one input type, cost, δ, profile and spawn, stepped as one batch."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": round(1 / DEFAULT_PARAMS.dt), "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        input_type: str = "U",
        cost: str = "c8",
        delta: float = 0.8,
        profile: str = "bounded",
        spawn: str = "circle",
        params: DiffDriveParams = DEFAULT_PARAMS,
        normalize_actions: bool = False,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        robot: str = "paper",
        **recipe_options: Any,
    ) -> None:
        """The options of ``DiffDriveEnv``, a recipe's environment among them (its docstring:
        ``robot``, ``recipe``, ``action_repeat``, ``latency``, ``last_actions``, …), and
        ``num_envs`` robots; ``max_episode_steps`` shortens (or lengthens) the robot's episodes."""
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ConfigError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise choice_error("render mode", render_mode, [None, *self.metadata["render_modes"]])
        self.render_mode = render_mode
        preset = robot
        params = preset_params(preset, params)
        options = RobotOptions.parse(params, input_type=input_type, cost=cost, delta=delta, profile=profile, spawn=spawn)
        if max_episode_steps is not None and max_episode_steps != params.max_episode_steps:
            options = replace(options, params=replace(params, max_episode_steps=int(max_episode_steps)))
        self.num_envs = num_envs
        self.robot = options
        self.params = options.params
        self._scale, self.single_action_space, self.single_observation_space = robot_spaces(self.robot, normalize_actions)
        self.recipe = recipe_robot_config(self.robot, preset, recipe_options)
        """The ``TrainConfig`` of a recipe's environment (``DiffDriveEnv.recipe``), or None: the plain robots."""
        if self.recipe is not None:
            self.single_observation_space = recipe_observation_space(self.robot, self.recipe)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self._env: BatchedDiffDrive | None = None
        self._robots: Any = None
        self._state = np.zeros((num_envs, 3))
        self._trails: list[list[tuple[float, float]]] = [[] for _ in range(num_envs)]

    def reset(self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Every robot starts a new episode: robot i's episodes are those of seed ``seed + i``
        (a fresh seed when none is given). ``options={"state": (num_envs, 3)}`` starts from given states."""
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0])
        seeds = list(seed) if isinstance(seed, list) else [int(seed) + i for i in range(self.num_envs)]
        if len(seeds) != self.num_envs:
            raise ConfigError(f"reset needs one seed or {self.num_envs} seeds, got {len(seeds)}")
        given = options.get("state") if options else None
        if given is not None:  # θ outside [−π, π) wrapped into it, as DiffDriveEnv does; finite and shape: checked by reset
            given = np.asarray(given, dtype=float)
            given = wrap_heading(given) if given.ndim and given.shape[-1] == 3 and np.isfinite(given).all() else given
        if self.recipe is not None:
            from ddrive.learn.recipe_env import RecipeRobots

            self._robots = RecipeRobots([replace(self.recipe, seed=s) for s in seeds])
            self._env = self._robots.env
            observation = self._robots.reset(given)
            state = self._env.state
        else:
            self._env = BatchedDiffDrive([self.robot.spec] * self.num_envs, seeds, self.params)
            observation = state = self._env.reset(given)
        self._remember(state, np.ones(self.num_envs, dtype=bool))
        return observation.astype(np.float32), self._info(state, np.zeros((self.num_envs, 2)))

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if self._env is None:
            raise ConfigError("call reset() before step()")
        actions = real_actions(actions, (self.num_envs, 2), "actions")  # exactly (num_envs, 2), real and finite
        if self.recipe is not None:
            return self._step_recipe(np.asarray(actions, dtype=float) * self._scale)
        out = self._env.step(np.asarray(actions, dtype=float) * self._scale)
        ended = out.terminated | out.truncated
        self._remember(out.state, ended)
        info = self._autoreset_info(out, ended, out.final_state, {})
        return out.state.astype(np.float32), out.reward.astype(np.float64), out.terminated.copy(), out.truncated.copy(), info

    def _step_recipe(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """One control period of a recipe's robots (``ddrive.learn.recipe_env``), with the same-step autoreset."""
        step = self._robots.step(actions)
        out = step.out
        ended = out.terminated | out.truncated
        self._remember(out.state, ended)
        extra = {"executed": out.executed.copy(), "_executed": np.ones(self.num_envs, dtype=bool)}
        info = self._autoreset_info(out, ended, step.observation, extra)
        return step.next_observation.astype(np.float32), step.reward.astype(np.float64), out.terminated.copy(), out.truncated.copy(), info

    def _autoreset_info(self, out: Any, ended: np.ndarray, final_obs: np.ndarray, extra: dict[str, Any]) -> dict[str, Any]:
        """The step's info as SyncVectorEnv's same-step autoreset gives it: a restarted robot's info is
        its reset's, the step's goes to ``final_info`` and its last observation (``final_obs``) to ``final_obs``."""
        info = self._info(out.state, np.where(ended[:, None], 0.0, out.omega_v)) | extra
        if ended.any():
            last = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(ended):
                last[i] = final_obs[i].astype(np.float32)
            final_info = self._info(out.final_state, out.omega_v) | extra
            for key in [k for k in final_info if k.startswith("_")]:
                final_info[key] = ended.copy()
            info |= {"final_obs": last, "_final_obs": ended.copy(), "final_info": final_info, "_final_info": ended.copy()}
        return info

    def render(self) -> tuple[np.ndarray, ...] | None:
        """Each robot's top-down drawing with its path since its episode began (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            return None
        from ddrive.sim.render import draw

        return tuple(draw(self._state[i], np.array(self._trails[i]), self.robot.spec.delta, self.params) for i in range(self.num_envs))

    def _remember(self, state: np.ndarray, restarted: np.ndarray) -> None:
        """Keep each robot's state and path for ``render`` (a restarted robot's path starts anew)."""
        self._state = np.asarray(state, dtype=float).copy()
        if self.render_mode is None:
            return
        for i in range(self.num_envs):
            if restarted[i]:
                self._trails[i] = []
            self._trails[i].append((float(self._state[i, 1]), float(self._state[i, 2])))

    def _info(self, state: np.ndarray, omega_v: np.ndarray) -> dict[str, Any]:
        from ddrive.sim.rewards import in_goal

        every = np.ones(self.num_envs, dtype=bool)
        reached = in_goal(state, self.robot.spec.delta)
        return {
            "d": distance(state), "_d": every, "alpha": heading_error(state), "_alpha": every,
            "in_goal": reached, "_in_goal": every.copy(), "is_success": reached.copy(), "_is_success": every.copy(),
            "omega_v": np.asarray(omega_v, dtype=float), "_omega_v": every.copy(),
        }
