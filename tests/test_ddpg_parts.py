"""Replay wrap-around, networks, and one DDPG update against a hand-written autograd reference."""

import math

import numpy as np
import pytest
import torch
from native_support import ENGINES

from ddrive.learn.config import TrainConfig
from ddrive.learn.networks import MLPLayout, backward, forward
from ddrive.learn.optim import AdamState, adam_step_, clip_grad_norm_
from ddrive.learn.replay import ReplayMemory
from ddrive.learn.trainer import PopulationTrainer


def test_replay_wraps_around_and_samples_only_stored_rows():
    memory = ReplayMemory(n_members=2, capacity=5, seeds=[0, 1])
    for i in range(7):
        value = np.full((2, 3), float(i))
        memory.add(value, value[:, :2], np.full(2, float(i)), value, np.zeros(2))
    assert memory.size == 5 and memory.position == 2
    assert memory.data[0, :, 5].tolist() == [5.0, 6.0, 2.0, 3.0, 4.0]  # reward column: 5 and 6 overwrote 0 and 1
    indices = memory.sample_indices(1000, step=3)
    assert indices.min() >= 0 and indices.max() <= 4
    assert set(indices[0].tolist()) == {0, 1, 2, 3, 4}
    batch = memory.sample(8, step=3)
    assert torch.equal(batch.obs[..., 0], batch.reward[..., 0]) and batch.obs.shape == (2, 8, 3)


def test_partially_filled_replay_samples_from_the_filled_part():
    memory = ReplayMemory(n_members=1, capacity=100, seeds=[0])
    for i in range(3):
        memory.add(np.zeros((1, 3)), np.zeros((1, 2)), np.array([float(i)]), np.zeros((1, 3)), np.zeros(1))
    assert memory.sample_indices(500, step=0).max() <= 2


def test_stacked_mlp_matches_torch_linear_layers_and_autograd():
    layout = MLPLayout((5, 7, 4, 1))
    flat = layout.glorot_uniform([3, 4], "test") + 0.01  # nonzero biases
    x = torch.randn(2, 6, 5, generator=torch.Generator().manual_seed(0))
    out, cache = forward(layout.layers(flat), x, keep=True)
    grad_out = torch.randn(2, 6, 1, generator=torch.Generator().manual_seed(1))
    grad_flat, grad_in = backward(layout.layers(flat), cache, grad_out, want_input=True)
    for m in range(2):
        modules, named = _reference_mlp(layout, flat[m])
        xm = x[m].clone().requires_grad_(True)
        ref = modules(xm)
        assert torch.allclose(out[m], ref, atol=1e-6)
        ref.backward(grad_out[m])
        expected = torch.cat([t.grad.T.reshape(-1) if t.dim() == 2 else t.grad for t in named])
        assert torch.allclose(grad_flat[m, : layout.n_weights], expected, atol=1e-6)
        assert torch.all(grad_flat[m, layout.n_weights :] == 0)
        assert torch.allclose(grad_in[m], xm.grad, atol=1e-6)


@pytest.mark.parametrize("sizes", [(5, 32, 32, 32, 1), (9, 64, 64, 1), (3, 16, 16, 16, 2)])
def test_a_member_alone_computes_what_it_computes_in_a_population_with_any_number_of_threads(sizes):
    layout = MLPLayout(sizes)
    flat = layout.glorot_uniform([3, 4, 5], "test") + 0.01
    x = torch.randn(3, 32, sizes[0], generator=torch.Generator().manual_seed(0))
    grad_out = torch.randn(3, 32, sizes[-1], generator=torch.Generator().manual_seed(1))
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        out, cache = forward(layout.layers(flat), x, keep=True)
        together = (out, *backward(layout.layers(flat), cache, grad_out, want_input=True))
        for n_threads in (1, 2, 3, 4, 8):  # MKL split a lone product's rows over 2 or 8 threads (AVX2)
            torch.set_num_threads(n_threads)
            for m in range(3):
                row = flat[m : m + 1].clone()
                out, cache = forward(layout.layers(row), x[m : m + 1], keep=True)
                alone = (out, *backward(layout.layers(row), cache, grad_out[m : m + 1], want_input=True))
                assert all(torch.equal(a[0], t[m]) for a, t in zip(alone, together, strict=True)), (n_threads, m)
    finally:
        torch.set_num_threads(threads)


def test_glorot_uniform_limits_and_zero_biases():
    layout = MLPLayout((3, 16, 2))
    flat = layout.glorot_uniform(list(range(200)), "init")
    w0 = flat[:, layout.slices[0][0]]
    limit = math.sqrt(6 / 19)
    assert w0.abs().max() <= limit and w0.abs().max() > 0.95 * limit
    assert w0.std().item() == pytest.approx(limit / math.sqrt(3), rel=0.03)
    assert torch.all(flat[:, layout.slices[0][1]] == 0)


def test_clip_grad_norm_matches_torch_per_member():
    grad = torch.tensor([[3.0, 4.0], [0.3, 0.4]])
    norms = clip_grad_norm_(grad, torch.tensor([[1.0], [1.0]]))
    assert norms.flatten().tolist() == pytest.approx([5.0, 0.5])
    reference = torch.nn.Parameter(torch.zeros(2))
    reference.grad = torch.tensor([3.0, 4.0])
    torch.nn.utils.clip_grad_norm_([reference], 1.0)
    assert torch.allclose(grad[0], reference.grad) and grad[1].tolist() == pytest.approx([0.3, 0.4])


def _reference_mlp(layout, row):
    layers, named = [], []
    for i, ((w, b), fan_in, fan_out) in enumerate(zip(layout.slices, layout.sizes[:-1], layout.sizes[1:], strict=True)):
        linear = torch.nn.Linear(fan_in, fan_out)
        with torch.no_grad():
            linear.weight.copy_(row[w].reshape(fan_in, fan_out).T)
            linear.bias.copy_(row[b])
        layers.append(linear)
        named += [linear.weight, linear.bias]
        if i < layout.n_layers - 1:
            layers.append(torch.nn.ReLU())
    return torch.nn.Sequential(*layers), named


def reference_critic_loss(trainer, before: dict, m: int, batch: tuple):
    """Member m's DDPG critic loss 0.5·mean((y − Q(s, a))²) in autograd, from the networks
    ``before`` the update, with the actor head, the actor and both networks' parameters."""
    s, a, r, s2, d = batch
    config = trainer.configs[m]
    limits = torch.tensor(config.robot.action_limits(config.input_type), dtype=torch.float32)
    head = (lambda z: limits * torch.tanh(z)) if config.profile.value == "bounded" else (lambda z: z)
    actor, actor_params = _reference_mlp(trainer.actor_layout, before["actor"][m])
    critic, critic_params = _reference_mlp(trainer.critic_layout, before["critic"][m])
    actor_t, _ = _reference_mlp(trainer.actor_layout, before["actor_target"][m])
    critic_t, _ = _reference_mlp(trainer.critic_layout, before["critic_target"][m])
    with torch.no_grad():
        y = r + 0.99 * (1 - d) * critic_t(torch.cat([s2, head(actor_t(s2))], dim=1))
    loss = 0.5 * ((y - critic(torch.cat([s, a], dim=1))) ** 2).mean()
    return loss, head, actor, actor_params, critic_params


def _flat_of(named):
    flat = torch.cat([t.detach().T.reshape(-1) if t.dim() == 2 else t.detach() for t in named])
    return torch.cat([flat, torch.zeros(-len(flat) % 64)])  # rows are zero-padded to 64


def _keras_adam(params, m, v, t, lr, eps=1e-7):
    """Hand-written Keras Adam on a list of tensors, returning the new values."""
    out_p, out_m, out_v = [], [], []
    for p, mi, vi in zip(params, m, v, strict=True):
        g = p.grad
        mi = 0.9 * mi + 0.1 * g
        vi = 0.999 * vi + 0.001 * g * g
        lr_t = lr * math.sqrt(1 - 0.999**t) / (1 - 0.9**t)
        out_p.append(p.detach() - lr_t * mi / (torch.sqrt(vi) + eps))
        out_m.append(mi)
        out_v.append(vi)
    return out_p, out_m, out_v


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("profile", ["bounded", "paper"])
def test_one_ddpg_update_matches_a_hand_written_reference(profile, engine):
    configs = [TrainConfig(input_type=i, profile=profile, seed=s, steps=1000, warmup_steps=0, engine=engine) for i, s in (("U", 0), ("Omega", 1))]
    trainer = PopulationTrainer(configs)
    gen = np.random.default_rng(0)
    for _ in range(64):
        trainer.replay.add(gen.normal(size=(2, 3)), gen.normal(size=(2, 2)) * 3, gen.normal(size=2) * 10, gen.normal(size=(2, 3)), (gen.random(2) < 0.2).astype(float))
    trainer.step = 5
    before = {name: getattr(trainer.nets, name).clone() for name in ("actor", "critic", "actor_target", "critic_target")}
    indices = trainer.replay.sample_indices(32, 5)
    trainer._learn()
    for m, _config in enumerate(configs):
        rows = trainer.replay.data[m, indices[m]]
        s, a, r, s2, d = rows[:, :3], rows[:, 3:5], rows[:, 5:6], rows[:, 6:9], rows[:, 9:10]
        loss, head, actor, actor_params, critic_params = reference_critic_loss(trainer, before, m, (s, a, r, s2, d))
        loss.backward()
        torch.nn.utils.clip_grad_norm_(critic_params, 1.0)
        zeros = [torch.zeros_like(p) for p in critic_params]
        new_critic, _, _ = _keras_adam(critic_params, zeros, zeros, 1, 1e-3)
        critic_new, _ = _reference_mlp(trainer.critic_layout, _flat_of(new_critic))
        for p in critic_new.parameters():
            p.requires_grad_(False)
        actor_loss = -critic_new(torch.cat([s, head(actor(s))], dim=1)).mean()
        actor_loss.backward()
        torch.nn.utils.clip_grad_norm_(actor_params, 1.0)
        zeros = [torch.zeros_like(p) for p in actor_params]
        new_actor, _, _ = _keras_adam(actor_params, zeros, zeros, 1, 1e-3)
        assert torch.allclose(trainer.nets.critic[m], _flat_of(new_critic), atol=1e-6)
        assert torch.allclose(trainer.nets.actor[m], _flat_of(new_actor), atol=1e-6)
        # soft updates: θ' ← τ·θ + (1 − τ)·θ'
        assert torch.allclose(trainer.nets.actor_target[m], 0.001 * _flat_of(new_actor) + 0.999 * before["actor_target"][m], atol=1e-7)
        assert torch.allclose(trainer.nets.critic_target[m], 0.001 * _flat_of(new_critic) + 0.999 * before["critic_target"][m], atol=1e-7)
    assert not torch.equal(trainer.nets.actor, before["actor"])


def test_one_td3_update_matches_a_hand_written_reference():
    """Twin critics regress to the smaller target value of the smoothed target action; the
    actor and the targets move only every second update (TD3, policy_delay = 2)."""
    from ddrive import rng
    from ddrive.learn.recipes import recipe_fields

    configs = [TrainConfig(input_type=i, seed=s, steps=1000, warmup_steps=0, **recipe_fields("paper+td3")) for i, s in (("U", 0), ("Omega", 1))]
    trainer = PopulationTrainer(configs)
    gen = np.random.default_rng(1)
    for _ in range(64):
        trainer.replay.add(gen.normal(size=(2, 3)), gen.normal(size=(2, 2)) * 3, gen.normal(size=2) * 10, gen.normal(size=(2, 3)), (gen.random(2) < 0.2).astype(float))
    names = ("actor", "critic", "actor_target", "critic_target")
    trainer.step = 5  # update 5 of a delay of 2: the critics only
    before = {name: getattr(trainer.nets, name).clone() for name in names}
    indices = trainer.replay.sample_indices(32, 5)
    trainer._learn()
    assert torch.equal(trainer.nets.actor, before["actor"]) and torch.equal(trainer.nets.actor_target, before["actor_target"])
    assert torch.equal(trainer.nets.critic_target, before["critic_target"])
    for m, config in enumerate(configs):
        rows = trainer.replay.data[m, indices[m]]
        s, a, r, s2, d = rows[:, :3], rows[:, 3:5], rows[:, 5:6], rows[:, 6:9], rows[:, 9:10]
        limits = torch.tensor(config.robot.action_limits(config.input_type), dtype=torch.float32)
        actor_t, _ = _reference_mlp(trainer.actor_layout, before["actor_target"][m])
        critic_t = [_reference_mlp(trainer.critic_layout, before["critic_target"][m + 2 * k])[0] for k in (0, 1)]
        z = torch.tensor(rng.normals(rng.stream_keys([config.seed], "td3-smoothing"), 5, 64)[0].reshape(32, 2), dtype=torch.float32)
        with torch.no_grad():
            smoothed = limits * torch.tanh(actor_t(s2)) + torch.clamp(0.2 * limits * z, -0.5 * limits, 0.5 * limits)
            smoothed = torch.maximum(torch.minimum(smoothed, limits), -limits)
            x2 = torch.cat([s2, smoothed], dim=1)
            y = r + 0.99 * (1 - d) * torch.minimum(critic_t[0](x2), critic_t[1](x2))
        for k in (0, 1):
            critic, critic_params = _reference_mlp(trainer.critic_layout, before["critic"][m + 2 * k])
            (0.5 * ((y - critic(torch.cat([s, a], dim=1))) ** 2).mean()).backward()
            torch.nn.utils.clip_grad_norm_(critic_params, 1.0)
            zeros = [torch.zeros_like(p) for p in critic_params]
            new_critic, _, _ = _keras_adam(critic_params, zeros, zeros, 1, 1e-3)
            assert torch.allclose(trainer.nets.critic[m + 2 * k], _flat_of(new_critic), atol=1e-6)
    trainer.step = 6  # the next update: the actor under the updated first critic, then every target
    critics_before = trainer.nets.critic.clone()
    indices = trainer.replay.sample_indices(32, 6)
    trainer._learn()
    for m, config in enumerate(configs):
        s = trainer.replay.data[m, indices[m]][:, :3]
        limits = torch.tensor(config.robot.action_limits(config.input_type), dtype=torch.float32)
        actor, actor_params = _reference_mlp(trainer.actor_layout, before["actor"][m])
        critic1, _ = _reference_mlp(trainer.critic_layout, trainer.nets.critic[m])
        for p in critic1.parameters():
            p.requires_grad_(False)
        (-critic1(torch.cat([s, limits * torch.tanh(actor(s))], dim=1)).mean()).backward()
        torch.nn.utils.clip_grad_norm_(actor_params, 1.0)
        zeros = [torch.zeros_like(p) for p in actor_params]
        new_actor, _, _ = _keras_adam(actor_params, zeros, zeros, 1, 1e-3)
        assert torch.allclose(trainer.nets.actor[m], _flat_of(new_actor), atol=1e-6)
        assert torch.allclose(trainer.nets.actor_target[m], 0.001 * _flat_of(new_actor) + 0.999 * before["actor_target"][m], atol=1e-7)
        for row in (m, m + 2):
            assert torch.allclose(trainer.nets.critic_target[row], 0.001 * trainer.nets.critic[row] + 0.999 * before["critic_target"][row], atol=1e-7)
    assert not torch.equal(trainer.nets.critic, critics_before)


def test_adam_step_is_keras_form():
    params, grad = torch.tensor([[1.0, -2.0]]), torch.tensor([[0.5, -0.1]])
    state = AdamState.zeros_like(params)
    adam_step_(params, grad, state, 0.1, 1e-7)
    # after one step m/(sqrt(v)) = sign(g) and lr_t = lr·sqrt(0.001)/0.1
    step = 0.1 * math.sqrt(0.001) / 0.1 * (0.05 / (math.sqrt(0.001 * 0.25) + 1e-7))
    assert params[0, 0].item() == pytest.approx(1.0 - step, rel=1e-6)
    # second step, by hand: m = 0.9·0.1·g + 0.1·g, v = 0.999·0.001·g² + 0.001·g²
    adam_step_(params, grad, state, 0.1, 1e-7)
    g = 0.5
    m, v = 0.09 * g + 0.1 * g, 0.000999 * g * g + 0.001 * g * g
    second = 0.1 * math.sqrt(1 - 0.999**2) / (1 - 0.9**2) * m / (math.sqrt(v) + 1e-7)
    assert params[0, 0].item() == pytest.approx(1.0 - step - second, rel=1e-6)


def test_warmup_rule_first_gradient_step_after_step_100():
    trainer = PopulationTrainer([TrainConfig(steps=200)])
    trainer.run(101)  # steps 0 … 100: no learning
    assert trainer.nets.actor_adam.t == 0
    trainer.run(102)  # step 101 > 100: the first gradient step
    assert trainer.nets.actor_adam.t == 1 and trainer.replay.size == 102


def test_timeout_terminal_switch_marks_truncation_as_done():
    params = dict(steps=810, warmup_steps=1000)
    for switch, expected in ((False, 0.0), (True, 1.0)):
        trainer = PopulationTrainer([TrainConfig(timeout_terminal=switch, seed=3, noise_sigma=0.0, **params)])
        trainer.act = lambda states: np.zeros((len(states), 2))  # stand still: the episode can only time out
        trainer.run(800)
        assert trainer.replay.data[0, 799, 9].item() == expected
        assert trainer.replay.data[0, :799, 9].sum().item() == 0.0


def test_divergence_is_detected():
    # absurd exploration noise with unbounded actions throws the robot to 1e36 m: rewards overflow float32
    trainer = PopulationTrainer([TrainConfig(steps=400, profile="paper", noise_sigma=1e38), TrainConfig(steps=400, seed=1)])
    trainer.run()
    assert trainer.failed[0] is not None and "non-finite" in trainer.failed[0]
    assert trainer.failed[1] is None and torch.isfinite(trainer.nets.actor[1]).all()
    assert trainer.step == 400


def test_a_run_whose_members_all_failed_stops_early():
    trainer = PopulationTrainer([TrainConfig(steps=5000, critic_lr=1e30, actor_lr=1e30)])
    trainer.run()
    assert trainer.failed[0] is not None and trainer.done and trainer.step < 300
