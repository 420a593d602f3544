"""The native engine's step around its update, bit for bit against what it replaces.

Besides the gradient step, the native engine runs in C the actor's action (``act.c``, torch's
bits), whole held control periods (``held_steps.c``, NumPy's bits, see test_held_loop.py), the
counter-based uniforms (``uniforms.c``, NumPy's bits), and reads each minibatch where it lies in
the replay memory. NumPy and torch are the definitions here; every comparison is of bytes.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch
from native_support import requires_native

from ddrive import rng
from ddrive.learn.config import TrainConfig
from ddrive.learn.networks import MLPLayout, forward
from ddrive.learn.noise import BatchedNoise, NoiseParams, annealed_sigma
from ddrive.learn.policy import ActorHead
from ddrive.learn.recipes import recipe_fields
from ddrive.learn.replay import ReplayMemory
from ddrive.learn.trainer import PopulationTrainer

pytestmark = requires_native


def _random_actor(sizes: tuple[int, ...], n_members: int, seed: int) -> tuple[torch.Tensor, MLPLayout]:
    layout = MLPLayout(sizes)
    flat = layout.glorot_uniform(list(range(n_members)), "test-actor")
    gen = np.random.default_rng(seed)
    flat += torch.from_numpy(gen.normal(0.0, 0.3, flat.shape).astype(np.float32))  # biases too, and larger weights
    return flat.contiguous(), layout


@pytest.mark.parametrize("sizes", [(3, 16, 16, 16, 2), (7, 16, 16, 16, 2), (3, 16, 2), (5, 16, 16, 2)])
@pytest.mark.parametrize("bounded", ["all", "none", "mixed"])
def test_the_c_actor_gives_torchs_bits(sizes, bounded):
    from ddrive.learn.native.act import NativeActor

    p = 4
    actor, layout = _random_actor(sizes, p, seed=len(sizes))
    profiles = {"all": ["bounded"] * p, "none": ["paper"] * p, "mixed": ["bounded", "paper", "paper", "bounded"]}[bounded]
    head = ActorHead([TrainConfig(input_type=("U", "Omega")[m % 2], profile=profiles[m], seed=m) for m in range(p)])
    native = NativeActor(actor, sizes, head)
    layers = layout.layers(actor)
    gen = np.random.default_rng(1)
    for spread in (1e-3, 1.0, 30.0):
        obs = gen.normal(0.0, spread, (p, sizes[0]))
        with torch.no_grad():
            z, _ = forward(layers, torch.from_numpy(obs.astype(np.float32))[:, None, :])
            action = head(z)[:, 0, :].double().numpy()
        assert native.linear(obs).numpy().tobytes() == z.numpy().tobytes()
        got = native.action(obs)
        assert got.dtype == np.float64 and got.tobytes() == action.tobytes()
    if bounded == "all":
        assert np.abs(got).max() > 0.1 and np.all(np.abs(got) <= head.scale.numpy()[:, 0, :])


def test_the_c_actor_is_used_only_where_torch_sums_in_order():
    from ddrive.learn.native.act import actor_for

    def native_actor(**fields):
        return PopulationTrainer([TrainConfig(steps=200, engine="native", **fields)]).parts.act

    assert native_actor(**recipe_fields("parking+relnoise+td3")) is not None
    assert native_actor(**recipe_fields("recommended")) is not None  # the last actions widen the input to 7
    assert native_actor(actor_hidden=(32, 32)) is None  # 32 × 32 ≥ 400: torch's bmm takes another path
    assert native_actor(**recipe_fields("parking+relnoise+sincos")) is None  # features made in torch
    actor, layout = _random_actor((3, 16, 2), 2, seed=0)
    head = ActorHead([TrainConfig(seed=m) for m in range(2)])
    assert actor_for(actor, layout.layers(actor), (3, 16, 2), head, "raw") is not None


def test_where_the_c_actor_would_differ_from_torch_the_engine_keeps_torchs(monkeypatch, caplog):
    from ddrive.learn.native import act

    exact = act.NativeActor.linear
    monkeypatch.setattr(act.NativeActor, "linear", lambda self, obs: torch.nextafter(exact(self, obs), torch.tensor(np.inf)))
    with caplog.at_level(logging.WARNING, logger="ddrive"):
        trainer = PopulationTrainer([TrainConfig(**recipe_fields("parking"), steps=300, engine="native")])
    assert trainer.parts.act is None
    assert "acts with torch: its C actor gave another linear output than torch in round 0 of the probe" in caplog.text
    trainer.run()  # and trains with torch's actor


def _filled(configs: list[TrainConfig]) -> PopulationTrainer:
    trainer = PopulationTrainer(configs)
    gen = np.random.default_rng(3)
    p = len(configs)
    for _ in range(80):
        trainer.replay.add(gen.normal(size=(p, 3)), gen.normal(size=(p, 2)) * 3, gen.normal(size=p) * 10, gen.normal(size=(p, 3)), (gen.random(p) < 0.2).astype(float))
    return trainer


@pytest.mark.parametrize("recipe", ["paper", "parking+relnoise+td3"])
def test_the_update_reading_the_replay_in_place_equals_the_update_on_copied_rows(recipe):
    from ddrive.learn.update import step_on_copied_rows

    configs = [TrainConfig(**recipe_fields(recipe), input_type=i, seed=s, warmup_steps=0, engine="native") for i, s in (("U", 0), ("Omega", 1), ("U", 2))]
    in_place, copied = _filled(configs), _filled(configs)
    smoothing = in_place.settings.smoothing
    assert smoothing == (recipe != "paper")
    for k in range(12):
        rows = in_place.replay.sample_rows(32, 100 + k)
        draws = in_place._smoothing_draws.at(100 + k) if smoothing else None
        actor_step = k % 2 == 0
        got = in_place.update.step_on_replay(in_place.replay, rows, "raw", draws, actor_step)
        expected = step_on_copied_rows(copied.update, copied.replay, rows, "raw", draws, actor_step)
        for a, b in zip(got, expected, strict=True):
            assert (a is None and b is None) or torch.equal(a, b)
    for name in ("actor", "critic", "actor_target", "critic_target"):
        assert torch.equal(getattr(in_place.nets, name), getattr(copied.nets, name)), name
    assert not torch.equal(in_place.nets.critic, _filled(configs).nets.critic)  # the updates did something


def test_c_uniform_blocks_are_numpys():
    from ddrive.learn.native import uniforms

    gen = np.random.default_rng(5)
    keys = gen.integers(0, 2**63, 9, dtype=np.uint64) * np.uint64(2) + np.uint64(1)
    for first, count, n in ((0, 1, 1), (3, 32, 64), (2**45 + 11, 5, 3), (999, 64, 2)):
        assert uniforms.uniform_blocks(keys, first, count, n).tobytes() == rng.numpy_uniform_blocks(keys, first, count, n).tobytes()
    assert uniforms.checked_uniform_blocks() is uniforms.uniform_blocks
    draws = rng.StepDraws(keys, 6, normal=True, blocks=uniforms.uniform_blocks)
    assert draws.at(70).tobytes() == rng.normals(keys, 70, 6).tobytes()  # the C uniforms under NumPy's normals
    assert rng.StepDraws(keys, 5, blocks=uniforms.uniform_blocks).at(3).tobytes() == rng.uniforms(keys, 3, 5).tobytes()


def test_annealed_sigma_in_blocks_equals_each_step_alone():
    params = [NoiseParams(sigma=0.3, anneal_steps=150, floor=0.2, scale=(2.84, 0.22)), NoiseParams(sigma=1.0, anneal_steps=0),
              NoiseParams(sigma=0.5, anneal_steps=1000, floor=0.0), NoiseParams(kind="ou", sigma=0.7, anneal_steps=77, floor=0.1)]
    noise = BatchedNoise(params, [0, 1, 2, 3])
    steps = [0, 1, 63, 64, 65, 5, 149, 150, 151, 400, 999, 1000, 1001, 12_345]
    for step in steps:
        expected = annealed_sigma(noise.sigma, noise.anneal_steps, step, noise.floor)
        assert noise.sigma_at(step).tobytes() == expected.tobytes(), step
    assert noise.sigma_at(1000)[0].tolist() == pytest.approx([0.3 * 0.2 * 2.84, 0.3 * 0.2 * 0.22])  # at its floor
    assert noise.sigma_at(75)[2, 0] == pytest.approx(0.5 * (1 - 75 / 1000))


def test_replay_rows_round_as_astype_including_overflow():
    replay = ReplayMemory(2, 4, [0, 1])
    obs = np.array([[0.1, 1e-50, -3.0], [np.pi, 2.5, -1e300]])
    reward = np.array([1e39, -7.3])
    replay.add(obs, np.array([[0.25, -2.84], [1 / 3, 0.0]]), reward, obs[::-1], np.array([0.0, 1.0]))
    expected = np.concatenate([obs, [[0.25, -2.84], [1 / 3, 0.0]], reward[:, None], obs[::-1], [[0.0], [1.0]]], axis=1)
    with np.errstate(over="ignore"):
        assert replay.data[:, 0].numpy().tobytes() == expected.astype(np.float32).tobytes()
    assert np.isinf(replay.data[0, 0, 5].item()) and replay.data[1, 0, 2].item() == -np.inf
    assert replay.position == 1 and replay.size == 1


def test_a_non_finite_weight_fails_its_member_and_a_large_finite_row_does_not():
    trainer = PopulationTrainer([TrainConfig(seed=s, steps=300, engine="native") for s in range(3)])
    trainer.nets.critic_target[1, 7] = float("nan")
    trainer.nets.actor[2, :] = 3e38  # finite, though the row's sum overflows
    trainer._check_finite()
    assert trainer.failed[0] is None and trainer.failed[2] is None
    assert trainer.failed[1] == "a loss or weight became NaN or infinite by step 0"
