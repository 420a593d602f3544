"""The batched environment against P scalar Gymnasium environments, auto-reset, determinism, check_env."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import ddrive  # noqa: F401  (registers the environment)
from ddrive.errors import ConfigError
from ddrive.integrations.gym_env import ENV_ID, DiffDriveEnv
from ddrive.sim.env import BatchedDiffDrive, RobotSpec

MIXED_SPECS = [
    RobotSpec("U", "c1", 0.8, "bounded"),
    RobotSpec("Omega", "c2", 1.0, "bounded"),
    RobotSpec("U", "c3", 1.2, "paper"),
    RobotSpec("Omega", "c4", 0.8, "paper"),
    RobotSpec("U", "c5", 1.0, "bounded", "disk"),
    RobotSpec("Omega", "c6", 1.2, "bounded"),
    RobotSpec("U", "c7", 0.8, "bounded"),
    RobotSpec("U", "c8", 1.0, "bounded"),
    RobotSpec("Omega", "c8", 1.2, "bounded"),
]


def policy_actions(gen, specs, states):
    """Mostly forward driving with large noise, so that robots escape, clip and truncate."""
    actions = []
    for spec, _q in zip(specs, states, strict=True):
        if spec.input_type.value == "U":
            actions.append([gen.normal(0, 4), 1.2 + gen.normal(0, 0.5)])
        else:
            actions.append([45 + gen.normal(0, 10), 40 + gen.normal(0, 10)])
    return np.array(actions)


def test_batch_equals_scalar_environments_step_by_step():
    specs = MIXED_SPECS
    batch = BatchedDiffDrive(specs, seeds=list(range(len(specs))))
    scalars = [DiffDriveEnv(s.input_type.value, s.cost, s.delta, s.profile.value, s.spawn.value) for s in specs]
    state = batch.reset()
    for env, q in zip(scalars, state, strict=True):
        env.reset(options={"state": q})
    gen = np.random.default_rng(7)
    ends = {"terminated": 0, "truncated": 0}
    for _ in range(1700):
        actions = policy_actions(gen, specs, state)
        out = batch.step(actions)
        for p, env in enumerate(scalars):
            obs, r, term, trunc, info = env.step(actions[p])
            assert np.array_equal(obs, out.final_state[p].astype(np.float32))
            assert r == out.reward[p]
            assert (term, trunc) == (bool(out.terminated[p]), bool(out.truncated[p]))
            assert info["in_goal"] == bool(out.in_goal[p])
            assert np.array_equal(info["omega_v"], out.omega_v[p])
            if term or trunc:
                ends["terminated" if term else "truncated"] += 1
                env.reset(options={"state": out.state[p]})
        state = out.state
    assert ends["terminated"] > 0 and ends["truncated"] > 0


def test_auto_reset_gives_new_start_and_counts_episodes():
    batch = BatchedDiffDrive([RobotSpec("U", "c1", 1.0)], seeds=[3], params=ddrive.sim.model.DiffDriveParams(max_episode_steps=5))
    first = batch.reset()
    for k in range(1, 6):
        out = batch.step(np.zeros((1, 2)))
        assert out.episode_step[0] == k and out.episode_index[0] == 0
    assert out.truncated[0] and not out.terminated[0]
    assert np.array_equal(out.final_state, first)  # zero action: the robot stayed put
    assert not np.array_equal(out.state, first)  # … and was reset to episode 1's start
    assert np.array_equal(out.state, batch.start_states(np.array([0]), np.array([1])))
    assert batch.episode_index[0] == 1 and batch.episode_step[0] == 0


def test_leaving_the_world_terminates_with_the_out_cost():
    batch = BatchedDiffDrive([RobotSpec("U", "c1", 1.0)], seeds=[0])
    batch.reset(np.array([[0.0, 2.499, 0.0]]))
    out = batch.step(np.array([[0.0, 1.0]]))  # x = 2.504 > 2.5
    assert out.terminated[0] and not out.truncated[0]
    assert out.reward[0] == pytest.approx(-(2.504**2) - 100)


def test_bounded_profile_clips_and_paper_does_not():
    batch = BatchedDiffDrive([RobotSpec("U", "c1", 1.0, "bounded"), RobotSpec("U", "c1", 1.0, "paper")], seeds=[0, 1])
    out = batch.step(np.array([[10.0, -5.0], [10.0, -5.0]]))
    assert out.applied_action.tolist() == [[np.pi, -1.0], [10.0, -5.0]]


def test_member_sees_the_same_episodes_in_any_batch():
    alone = BatchedDiffDrive([RobotSpec("U", "c8", 0.8)], seeds=[42])
    crowd = BatchedDiffDrive(MIXED_SPECS[:3] + [RobotSpec("U", "c8", 0.8)], seeds=[1, 2, 3, 42])
    for episode in range(5):
        a = alone.start_states(np.array([0]), np.array([episode]))
        b = crowd.start_states(np.array([3]), np.array([episode]))
        assert np.array_equal(a, b)


def test_same_seed_same_rollout():
    def run():
        env = gym.make(ENV_ID, input_type="Omega", cost="c5")
        obs, _ = env.reset(seed=11)
        env.action_space.seed(11)
        trace = [obs]
        for _ in range(50):
            obs, r, *_ = env.step(env.action_space.sample())
            trace.append(np.append(obs, r))
        return np.concatenate(trace)

    assert np.array_equal(run(), run())


@pytest.mark.parametrize("input_type", ["U", "Omega", "Ω"])
@pytest.mark.parametrize("profile", ["bounded", "paper"])
def test_check_env(input_type, profile):
    env = gym.make(ENV_ID, input_type=input_type, profile=profile)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # advice about non-normalised action spaces is not a failure
        check_env(env.unwrapped, skip_render_check=True)


def test_gym_env_reset_from_a_given_state_and_info():
    env = gym.make(ENV_ID, input_type="Omega", cost="c1", delta=1.0)
    obs, info = env.reset(options={"state": [0.1, 0.03, 0.0]})
    assert obs.dtype == np.float32 and obs.tolist() == pytest.approx([0.1, 0.03, 0.0])
    assert info["in_goal"] and info["d"] == pytest.approx(0.03)
    _, r, _, _, info = env.step(np.array([1.0, 1.0], dtype=np.float32))
    assert info["omega_v"] == pytest.approx([0.0, 0.026])  # equal wheels: straight at r·ω
    assert r == pytest.approx(-(0.01 + (0.03 + 0.005 * np.cos(0.1) * 0.026) ** 2 + (0.005 * np.sin(0.1) * 0.026) ** 2 - 100))


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"cost": "c0"}, "unknown cost 'c0'; allowed: 'c1'"),
        ({"input_type": "wheels"}, "unknown input type 'wheels'; allowed: 'U', 'Omega', 'Ω'"),
        ({"delta": 2.0}, r"unknown delta 2.0; allowed: 0.8, 1.0, 1.2"),
        ({"profile": "soft"}, "unknown profile 'soft'; allowed: 'bounded', 'paper'"),
        ({"spawn": "square"}, "unknown spawn 'square'; allowed: 'circle', 'disk'"),
    ],
)
def test_bad_values_raise_clear_value_errors(kwargs, pattern):
    with pytest.raises(ValueError, match=pattern):
        DiffDriveEnv(**kwargs)
    with pytest.raises(ValueError, match=pattern):
        RobotSpec(**kwargs)


def test_nan_action_is_refused():
    env = DiffDriveEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="nan.*not a finite number"):
        env.step(np.array([np.nan, 0.0]))
    batch = BatchedDiffDrive([RobotSpec()] * 2, seeds=[0, 1])
    with pytest.raises(ConfigError, match="robot 1"):
        batch.step(np.array([[0.0, 0.0], [0.0, np.inf]]))


def test_numpys_held_loop_runs_whole_periods_as_step_held_does():
    """``NumpyHeldLoop.period``, the reference of the native loop's whole periods, against the
    environment's own step-by-step held periods: the same bits in every field."""
    import copy

    from ddrive.sim.env import NumpyHeldLoop

    specs = [RobotSpec(i, c, d, p) for i, c, d, p in (("U", "c8", 0.8, "bounded"), ("Omega", "c3", 1.0, "bounded"), ("Omega", "c5", 1.2, "paper"), ("U", "c1", 1.0, "paper"))]
    plain = BatchedDiffDrive(specs, [0, 1, 2, 3])
    looped = copy.deepcopy(plain)
    looped.held_period_loop = NumpyHeldLoop(looped)
    gen = np.random.default_rng(4)
    ended = clipped = 0
    for _ in range(120):
        actions, repeat = gen.normal(0, 6, (4, 2)), gen.integers(1, 13, 4)
        a, b = plain.step_held(actions, repeat), looped.step_held(actions, repeat)
        for field in ("state", "final_state", "reward", "terminated", "truncated", "applied_action", "omega_v", "in_goal", "episode_index", "episode_step"):
            assert np.asarray(getattr(a, field)).tobytes() == np.asarray(getattr(b, field)).tobytes(), field
        ended += int((a.terminated | a.truncated).sum())
        clipped += int((a.applied_action != actions).any(axis=1)[:2].sum())  # the bounded robots
    assert ended > 0 and clipped > 0


def test_the_public_view_of_the_environment_and_a_start_kind_of_its_perturbations():
    """What other modules read of the environment is public: limits, δ, rewards."""
    from ddrive.sim.model import DEFAULT_PARAMS, euler_step
    from ddrive.sim.perturbations import Perturbations, StartDistribution

    env = BatchedDiffDrive([RobotSpec("U", "c8", 0.8), RobotSpec("Omega", "c3", 1.2, "paper")], seeds=[0, 1])
    assert np.array_equal(env.limits[0], DEFAULT_PARAMS.action_limits("U")) and np.isinf(env.limits[1]).all()
    assert np.array_equal(env.goal_delta, [0.8, 1.2]) and env.perturbations is None and env.domain is None
    start, actions = env.state.copy(), np.array([[0.4, 0.3], [6.0, 4.0]])
    out = env.step(actions)
    assert np.array_equal(out.reward, env.rewards(euler_step(start, out.omega_v), start)) and out.executed is out.omega_v
    disk = BatchedDiffDrive([RobotSpec()] * 300, seeds=list(range(300)), domains=[Perturbations(starts=StartDistribution("disk"))] * 300)
    radius = np.hypot(disk.state[:, 1], disk.state[:, 2])
    assert disk.domain is None and radius.max() <= 1.0 and radius.min() < 0.5  # the robots' circle spawn overridden by the disc
