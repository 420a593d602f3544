"""Stable-Baselines3 on ddrive's batched environment: ``SB3VecEnv`` is an SB3 ``VecEnv`` over
``DiffDriveVectorEnv``, so SB3's algorithms step every robot in one NumPy call.

    from stable_baselines3 import TD3
    from ddrive.integrations.sb3 import SB3VecEnv
    model = TD3("MlpPolicy", SB3VecEnv(num_envs=8, input_type="U", cost="c8", normalize_actions=True))
    model.learn(10_000)

SB3 is not a dependency of ddrive: install it to use this module.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from ddrive.integrations.gym_vector import DiffDriveVectorEnv

INFO_KEYS = ("d", "alpha", "in_goal", "is_success")
"""What each robot's info carries: its distance and heading error, whether it is in Q_s, and
``is_success`` (the same, which SB3 logs as a success rate at an episode's end)."""


class SB3VecEnv(VecEnv):
    """SB3's view of ``DiffDriveVectorEnv(**kwargs)``: done is terminated or truncated, the last
    observation of an ended episode is ``info["terminal_observation"]`` and a time limit is flagged
    as ``info["TimeLimit.truncated"]``, as SB3 bootstraps on it. Each info carries ``INFO_KEYS``
    (an ended robot's of its episode's last state); ``render()`` tiles the robots' drawings."""

    def __init__(self, num_envs: int = 1, seed: int = 0, **kwargs: Any) -> None:
        self.env = DiffDriveVectorEnv(num_envs=num_envs, **kwargs)
        self.render_mode = self.env.render_mode
        super().__init__(num_envs, self.env.single_observation_space, self.env.single_action_space)
        self._seed = seed
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        obs, _ = self.env.reset(seed=self._seed)
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        assert self._actions is not None, "step_async comes first"
        obs, rewards, terminated, truncated, info = self.env.step(self._actions)
        ended = terminated | truncated
        infos: list[dict[str, Any]] = []
        for i in range(self.num_envs):
            source = info["final_info"] if ended[i] else info
            infos.append({key: source[key][i].item() for key in INFO_KEYS})
            if ended[i]:
                infos[i] |= {"terminal_observation": info["final_obs"][i], "TimeLimit.truncated": bool(truncated[i] and not terminated[i])}
        return obs, rewards.astype(np.float32), ended, infos

    def get_images(self) -> list[np.ndarray | None]:
        frames = self.env.render()
        return list(frames) if frames is not None else [None] * self.num_envs

    def close(self) -> None:
        self.env.close()

    def _count(self, indices: Any) -> int:
        return len(list(self._get_indices(indices)))

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        if attr_name == "render_mode":  # asked by VecEnv's constructor, before self.env is read otherwise
            return [self.env.render_mode] * self._count(indices)
        return [getattr(self.env, attr_name)] * self._count(indices)

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self.env, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list[Any]:
        return [getattr(self.env, method_name)(*method_args, **method_kwargs)] * self._count(indices)

    def env_is_wrapped(self, wrapper_class: Any, indices: Any = None) -> list[bool]:
        return [False] * self._count(indices)

    def seed(self, seed: int | None = None) -> list[int | None]:
        self._seed = 0 if seed is None else int(seed)
        return [self._seed + i for i in range(self.num_envs)]
