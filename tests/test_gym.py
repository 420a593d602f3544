"""Gymnasium conventions: rendering, the registered time limit, bounded observations, normalised
actions, both environment checkers and SB3's, the vector entry point with same-step autoreset."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import ddrive  # noqa: F401  (registers the environment)
from ddrive.integrations.gym_env import ENV_ID, DiffDriveEnv
from ddrive.sim.render import RENDER_SIZE


def _warnings_of(action) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        action()
    return [str(w.message) for w in caught]


def test_render_modes_and_the_frame_shows_the_robot_where_it_is():
    for mode in (None, "rgb_array"):
        env = gym.make(ENV_ID, render_mode=mode)
        env.reset(seed=0)
        frame = env.render()
        assert (frame is None) == (mode is None)
    env = DiffDriveEnv(render_mode="rgb_array")
    env.reset(options={"state": [0.0, 1.0, 1.0]})
    frame = env.render()
    assert frame.shape == (RENDER_SIZE, RENDER_SIZE, 3) and frame.dtype == np.uint8
    per_metre = RENDER_SIZE / (2 * 2.6)
    col, row = int((1.0 + 2.6) * per_metre), int((2.6 - 1.0) * per_metre)
    assert tuple(frame[row, col]) == (200, 50, 40)  # the robot, at (1, 1) m
    centre = int(2.6 * per_metre)
    assert tuple(frame[centre, centre]) == (40, 160, 60)  # the goal region at the origin
    for _ in range(40):
        env.step([0.0, 1.0])
    later = env.render()
    assert not np.array_equal(frame, later) and tuple(later[row, col]) != (200, 50, 40)  # it moved on, leaving a trail
    with pytest.raises(Exception, match="unknown render mode 'human'"):
        DiffDriveEnv(render_mode="human")


def test_the_environments_own_time_limit_and_a_bounded_observation_space_that_holds_every_observation():
    env = gym.make(ENV_ID, input_type="Omega")
    assert env.spec.max_episode_steps is None  # the environment truncates itself, at its robot's episode length
    space = env.observation_space
    assert np.all(np.isfinite(space.high)) and space.high[1] == pytest.approx(2.505, abs=1e-6) and space.high[0] == np.float32(math.pi)
    gen = np.random.default_rng(0)
    ends = {"terminated": 0, "truncated": 0}
    obs, _ = env.reset(seed=1)
    for _ in range(6000):
        obs, _, terminated, truncated, _ = env.step(env.action_space.high * np.array([1.0, gen.choice([1.0, -1.0], p=[0.97, 0.03])]))  # mostly straight on, at full speed
        assert space.contains(obs), obs
        if terminated or truncated:
            ends["terminated" if terminated else "truncated"] += 1
            obs, _ = env.reset()
    assert ends["terminated"] > 0  # the walls were reached, and the terminal observations still fit
    unbounded = DiffDriveEnv(profile="paper").observation_space
    assert np.isinf(unbounded.high[1])


def test_normalised_actions_are_scaled_to_the_limits():
    physical, normalised = DiffDriveEnv(input_type="Omega"), DiffDriveEnv(input_type="Omega", normalize_actions=True)
    assert normalised.action_space.low.tolist() == [-1, -1] and normalised.action_space.high.tolist() == [1, 1]
    for env in (physical, normalised):
        env.reset(options={"state": [0.2, 0.5, -0.3]})
    a, b = physical.step([19.0, -7.0]), normalised.step(np.array([19.0, -7.0]) / physical.action_space.high)
    np.testing.assert_allclose(a[0], b[0], rtol=1e-6) and np.testing.assert_allclose(a[4]["omega_v"], b[4]["omega_v"])
    with pytest.raises(Exception, match="normalize_actions needs bounded actions"):
        DiffDriveEnv(profile="paper", normalize_actions=True)


def test_both_gymnasium_checkers_and_sb3s_pass_with_only_the_explained_warning():
    """The default action space is in physical units on purpose (rad/s and m/s, as the paper's);
    that is the one thing the checkers recommend otherwise, and normalize_actions=True silences it."""
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    assert _warnings_of(lambda: check_env(gym.make(ENV_ID, normalize_actions=True).unwrapped)) == []  # made, so it has a spec to test render modes with
    assert _warnings_of(lambda: sb3_check_env(DiffDriveEnv(normalize_actions=True))) == []
    passive = gym.make(ENV_ID, normalize_actions=True)  # gym.make wraps in the passive checker
    assert _warnings_of(lambda: (passive.reset(seed=0), passive.step(passive.action_space.sample()), passive.render())) == []
    default = _warnings_of(lambda: check_env(gym.make(ENV_ID).unwrapped))
    assert len(default) == 1 and "symmetric and normalized space" in default[0]
    default = _warnings_of(lambda: sb3_check_env(DiffDriveEnv()))
    assert len(default) == 1 and "normalized Box action space" in default[0]


def test_the_vector_entry_point_steps_the_batched_env_with_same_step_autoreset():
    envs = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", cost="c3")
    assert envs.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP and envs.num_envs == 3
    first, _ = envs.reset(seed=7)
    again, _ = envs.reset(seed=7)
    np.testing.assert_array_equal(first, again)  # seeded
    np.testing.assert_allclose(np.hypot(first[:, 1], first[:, 2]), 1.0, rtol=1e-6)  # the unit circle
    envs = gym.wrappers.vector.RecordEpisodeStatistics(envs)
    envs.reset(seed=7)
    actions = np.tile([[0.0, 1.0]], (3, 1))  # straight ahead: every robot reaches a wall
    for _ in range(800):
        obs, reward, terminated, truncated, info = envs.step(actions)
        if terminated.any():
            break
    ended = np.flatnonzero(terminated)
    assert len(ended) and info["_final_obs"][ended].all() and not info["_final_obs"][~terminated].any()
    for i in ended:
        final = info["final_obs"][i]
        assert max(abs(final[1]), abs(final[2])) >= 2.5  # the last observation was at the wall ...
        assert abs(math.hypot(obs[i, 1], obs[i, 2]) - 1.0) < 1e-5  # ... and the new one is a start on the circle
        assert reward[i] <= -100  # c_out
    assert "episode" in info  # Gymnasium's episode statistics follow the same-step resets


def test_a_short_sb3_training_on_the_vector_env():
    from stable_baselines3 import TD3

    from ddrive.integrations.sb3 import SB3VecEnv

    env = SB3VecEnv(num_envs=4, input_type="U", cost="c8", normalize_actions=True, seed=3)
    model = TD3("MlpPolicy", env, learning_starts=50, seed=0, policy_kwargs={"net_arch": [16, 16]})
    model.learn(400)
    assert model.num_timesteps == 400
    action, _ = model.predict(env.reset(), deterministic=True)
    assert action.shape == (4, 2) and np.all(np.abs(action) <= 1)


@pytest.mark.parametrize(
    ("action", "message"),
    [
        (np.zeros((2, 1)), r"action must have shape \(2,\), got \(2, 1\)"),
        (np.zeros((1, 2)), r"action must have shape \(2,\), got \(1, 2\)"),
        ([[0.0], [1.0]], r"action must have shape \(2,\)"),
        (np.array([0.5 + 1j, 0.2]), "action must be real numbers"),
        (np.array([0.5, 0.2], dtype=complex), "action must be real numbers"),
        (["0.5", "0.2"], "action must be real numbers"),
        ([0.1, 0.2, 0.3], r"action must have shape \(2,\), got \(3,\)"),
        (np.array([0.0, np.inf]), "inf at .* is not a finite number"),
    ],
)
def test_step_takes_only_real_finite_actions_of_the_action_spaces_shape(action, message):
    for env in (DiffDriveEnv(), DiffDriveEnv(normalize_actions=True)):
        env.reset(seed=0)
        with pytest.raises(ValueError, match=message):
            env.step(action)


def test_valid_actions_step_as_before_whatever_their_real_dtype():
    steps = []
    for action in ([0.5, 0.25], np.array([0.5, 0.25]), np.array([0.5, 0.25], dtype=np.float32), (0.5, 0.25)):
        env = DiffDriveEnv()
        env.reset(options={"state": [0.3, 0.5, -0.2]})
        steps.append(env.step(action))
    for obs, reward, *_ in steps[1:]:
        assert obs.tobytes() == steps[0][0].tobytes() and reward == steps[0][1]
    env = DiffDriveEnv(input_type="Omega")
    env.reset(seed=0)
    env.step(np.array([3, -2]))  # integers are real numbers


@pytest.mark.parametrize(
    ("actions", "message"),
    [
        (np.zeros(6), r"actions must have shape \(3, 2\), got \(6,\)"),
        (np.zeros((2, 3)), r"actions must have shape \(3, 2\), got \(2, 3\)"),
        (np.zeros((3, 2, 1)), r"actions must have shape \(3, 2\)"),
        (np.zeros((3, 2), dtype=complex), "actions must be real numbers"),
        (np.full((3, 2), np.nan), "nan at .* is not a finite number"),
    ],
)
def test_the_vector_env_takes_only_real_finite_actions_of_shape_num_envs_by_2(actions, message):
    envs = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point")
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        envs.step(actions)
    envs.step(np.zeros((3, 2), dtype=np.float32))


def test_a_reset_state_outside_minus_pi_to_pi_is_wrapped_into_the_observation_space():
    env = DiffDriveEnv()
    obs, _ = env.reset(options={"state": [10.0, 0.5, 0.0]})
    assert env.observation_space.contains(obs) and obs[0] == np.float32(10.0 - 4 * np.pi)
    obs, _ = env.reset(options={"state": [1e308, 0.5, 0.0]})
    assert env.observation_space.contains(obs)
    obs, _ = env.reset(options={"state": [0.1, 0.5, 0.0]})
    assert env.state[0] == 0.1  # an ordinary heading keeps its bits
    envs = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="vector_entry_point")
    obs, _ = envs.reset(seed=0, options={"state": np.array([[7.0, 0.0, 0.5], [-0.2, 0.5, 0.0]])})
    assert envs.single_observation_space.contains(obs[0]) and obs[1, 0] == np.float32(-0.2)
