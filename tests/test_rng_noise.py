"""Counter-based streams, and the noise processes' statistics, annealing and restarts."""

import numpy as np
import pytest

from ddrive import rng
from ddrive.learn.noise import BatchedNoise, NoiseKind, NoiseParams, annealed_sigma


def test_uniforms_are_uniform_and_blocks_are_positions_of_one_stream():
    keys = rng.stream_keys(range(4), "test")
    u = rng.uniforms(keys, 0, 50000)
    assert u.min() >= 0 and u.max() < 1
    assert u.mean() == pytest.approx(0.5, abs=0.005) and u.var() == pytest.approx(1 / 12, rel=0.02)
    # block c of width n is draws c·n … c·n+n−1: block 1 of width 10 equals draws 10…19
    assert np.array_equal(rng.uniforms(keys, 1, 10), u[:, 10:20])
    assert np.array_equal(rng.uniforms(keys, np.array([1, 1, 1, 1]), 10), u[:, 10:20])


def test_normals_are_standard_and_streams_differ():
    z = rng.normals(rng.stream_keys([0, 1], "n"), 0, 40000)
    assert z.mean() == pytest.approx(0.0, abs=0.02) and z.std() == pytest.approx(1.0, abs=0.02)
    assert abs(np.corrcoef(z[0], z[1])[0, 1]) < 0.02
    assert rng.stream_key(0, "a") != rng.stream_key(0, "b") != rng.stream_key(1, "a")


@pytest.mark.parametrize("n, normal", [(2, True), (3, True), (32, False), (64, True)])
def test_step_draws_equal_the_per_step_draws_across_blocks(n, normal):
    keys = rng.stream_keys(range(300), "blocks")
    draws, alone = rng.StepDraws(keys, n, normal, block=7), rng.StepDraws(keys[5:6], n, normal, block=7)
    per_step = rng.normals if normal else rng.uniforms
    # forwards through several blocks, then jumps back and ahead (a resumed or restarted run)
    for counter in [*range(23), 3, 1000, 1006, 1007, 0]:
        expected = per_step(keys, counter, n)
        assert draws.at(counter).tobytes() == expected.tobytes()
        assert alone.at(counter).tobytes() == expected[5:6].tobytes()


def test_annealing_by_hand():
    sigma, anneal = np.array([1.0, 0.5]), np.array([800.0, 800.0])
    assert annealed_sigma(sigma, anneal, 0).tolist() == [1.0, 0.5]
    assert annealed_sigma(sigma, anneal, 200).tolist() == [0.75, 0.375]
    assert annealed_sigma(sigma, anneal, 800).tolist() == [0.0, 0.0]
    assert annealed_sigma(sigma, anneal, 5000).tolist() == [0.0, 0.0]


def test_gaussian_noise_statistics_follow_the_annealing():
    noise = BatchedNoise([NoiseParams(NoiseKind.GAUSSIAN, 1.0)] * 20000, seeds=range(20000))
    for step, sigma in ((0, 1.0), (400, 0.5), (600, 0.25)):
        sample = noise.sample(step)
        assert sample.mean() == pytest.approx(0.0, abs=0.02)
        assert sample.std() == pytest.approx(sigma, rel=0.02)
    assert np.all(noise.sample(800) == 0.0)


def test_ou_recursion_by_hand_and_restart():
    params = NoiseParams(NoiseKind.OU, sigma=0.5, theta=3.0, mu=0.0, dt=0.01, anneal_steps=800)
    noise = BatchedNoise([params], seeds=[5])
    noise.restart(np.array([0]), np.array([0]), step=0)
    x0 = noise.ou_state.copy()
    assert np.array_equal(x0, 0.5 * rng.normals(rng.stream_keys([5], "noise-reset"), 0, 2))
    sample = noise.sample(100)
    z = rng.normals(rng.stream_keys([5], "noise-step"), 100, 2)
    sigma = 0.5 * (1 - 100 / 800)
    assert sample == pytest.approx(x0 + 3.0 * (0.0 - x0) * 0.01 + sigma * np.sqrt(0.01) * z, abs=1e-15)
    # a restart after the annealing sets the state to μ exactly
    noise.restart(np.array([0]), np.array([7]), step=800)
    assert np.all(noise.ou_state == 0.0)


def test_ou_stationary_variance():
    # x' = (1 − θ·dt)·x + σ·sqrt(dt)·z has variance σ²/(2θ − θ²·dt) = 0.25/5.91 with σ held constant
    params = NoiseParams(NoiseKind.OU, sigma=0.5, theta=3.0, dt=0.01, anneal_steps=10**12)
    noise = BatchedNoise([params] * 5000, seeds=range(5000))
    noise.restart(np.arange(5000), np.zeros(5000, dtype=int), step=0)
    for step in range(400):
        sample = noise.sample(step)
    assert sample.var() == pytest.approx(0.25 / 5.91, rel=0.05)


def test_a_members_noise_does_not_depend_on_its_population():
    gaussian, ou = NoiseParams(NoiseKind.GAUSSIAN, 1.0), NoiseParams(NoiseKind.OU, 0.5)
    alone = BatchedNoise([ou], seeds=[9])
    crowd = BatchedNoise([gaussian, ou, gaussian], seeds=[1, 9, 2])
    for noise, members in ((alone, np.array([0])), (crowd, np.arange(3))):
        noise.restart(members, np.zeros(len(members), dtype=int), 0)
    for step in range(50):
        assert np.array_equal(alone.sample(step)[0], crowd.sample(step)[1])
