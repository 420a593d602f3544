"""Both engines' updates against one independent float64 autograd reference, over many updates.

The members differ in γ, τ, gradient clip, exploration noise and reward scale (so their
minibatches come from differently filled replay memories). The reference is written with
torch.nn layers and autograd in float64, Keras Adam by hand, member by member. What "the same"
means for the engines (``ddrive.learn.engines``): each agrees with this reference within
TOLERANCE after UPDATES updates; they are not bit-identical to each other.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from native_support import isa_params, use_isa

from ddrive.learn.config import TrainConfig
from ddrive.learn.policy import features
from ddrive.learn.recipes import recipe_fields
from ddrive.learn.trainer import PopulationTrainer

UPDATES = 60
TOLERANCE = 2e-4
"""Largest |engine − reference| of any parameter after UPDATES updates, relative to the largest
magnitude of its tensor. The float32 engines round every product and sum: measured against the
float64 reference, the torch engine ends 1.9e-6 (TD3) to 3.9e-6 (DDPG) from it and the native
engine 2.1e-5 (TD3) to 2.8e-5 (DDPG), the same on each of its vector paths. Giving member 0's
reference γ = 0.98 instead of 0.99, or a clip of 0.5 instead of 1, puts the engine 2.8e-3 to
2.2e-2 from it. 2e-4 is 7 times the largest rounding gap and 14 times smaller than the
smallest gap one wrong setting makes."""

MEMBERS = [
    dict(input_type="U", gamma=0.99, tau=0.001, grad_clip_norm=1.0, noise="gaussian", reward_scale=1.0, seed=0),
    dict(input_type="Omega", gamma=0.95, tau=0.01, grad_clip_norm=0.5, noise="ou", reward_scale=0.1, seed=1),
    dict(input_type="U", gamma=0.998, tau=0.005, grad_clip_norm=2.0, noise="ou", reward_scale=0.5, seed=2, profile="paper"),
    dict(input_type="Omega", gamma=0.9, tau=0.02, grad_clip_norm=0.25, noise="gaussian", reward_scale=2.0, seed=3, noise_sigma=3.0),
]


def _filled_trainer(engine: str, td3: bool) -> PopulationTrainer:
    """A population whose replay holds 300 transitions of its own exploration, before any update."""
    extra = recipe_fields("paper+td3") | {"recipe": "paper"} if td3 else {}
    configs = [TrainConfig(**(m | extra), steps=400, warmup_steps=10_000, engine=engine) for m in MEMBERS]
    trainer = PopulationTrainer(configs)
    trainer.run(300)
    return trainer


class _Net(torch.nn.Module):
    """One member's MLP in float64 torch.nn layers, from a flat float32 row (W [in, out] then b per layer)."""

    def __init__(self, layout, row: torch.Tensor) -> None:
        super().__init__()
        self.layers = torch.nn.ModuleList()
        for (w, b), fan_in, fan_out in zip(layout.slices, layout.sizes[:-1], layout.sizes[1:], strict=True):
            linear = torch.nn.Linear(fan_in, fan_out, dtype=torch.float64)
            with torch.no_grad():
                linear.weight.copy_(row[w].double().reshape(fan_in, fan_out).T)
                linear.bias.copy_(row[b].double())
            self.layers.append(linear)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < len(self.layers) - 1:
                x = torch.relu(x)
        return x

    def flat(self) -> torch.Tensor:
        """The parameters in the engine's flat layout (without its zero padding)."""
        return torch.cat([t for layer in self.layers for t in (layer.weight.detach().T.reshape(-1), layer.bias.detach())])


class _KerasAdam:
    """Keras Adam by hand: p ← p − lr·sqrt(1 − β₂ᵗ)/(1 − β₁ᵗ) · m / (sqrt(v) + ε)."""

    def __init__(self, params: list[torch.Tensor], lr: float, eps: float) -> None:
        self.params, self.lr, self.eps, self.t = params, lr, eps, 0
        self.m = [torch.zeros_like(p) for p in params]
        self.v = [torch.zeros_like(p) for p in params]

    def step(self, clip: float) -> None:
        torch.nn.utils.clip_grad_norm_(self.params, clip)
        self.t += 1
        rate = self.lr * math.sqrt(1 - 0.999**self.t) / (1 - 0.9**self.t)
        with torch.no_grad():
            for p, m, v in zip(self.params, self.m, self.v, strict=True):
                m.mul_(0.9).add_(0.1 * p.grad)
                v.mul_(0.999).add_(0.001 * p.grad * p.grad)
                p.sub_(rate * m / (v.sqrt() + self.eps))
                p.grad = None


class _ReferenceMember:
    """One member's DDPG or TD3 update in float64 autograd, independent of ddrive's networks code."""

    def __init__(self, trainer: PopulationTrainer, m: int) -> None:
        nets, config = trainer.nets, trainer.configs[m]
        self.config = config
        rows = [m, trainer.n_members + m] if trainer.twin else [m]
        self.actor = _Net(trainer.actor_layout, nets.actor[m])
        self.actor_target = _Net(trainer.actor_layout, nets.actor_target[m])
        self.critics = [_Net(trainer.critic_layout, nets.critic[r]) for r in rows]
        self.critic_targets = [_Net(trainer.critic_layout, nets.critic_target[r]) for r in rows]
        self.actor_adam = _KerasAdam(list(self.actor.parameters()), config.actor_lr, config.adam_epsilon)
        self.critic_adams = [_KerasAdam(list(c.parameters()), config.critic_lr, config.adam_epsilon) for c in self.critics]
        limits = torch.tensor(config.robot.action_limits(config.input_type), dtype=torch.float64)
        self.bounded = config.profile.value == "bounded"
        self.scale = limits if self.bounded else torch.ones(2, dtype=torch.float64)

    def head(self, z: torch.Tensor) -> torch.Tensor:
        return self.scale * torch.tanh(z) if self.bounded else z

    def step(self, s, a, r, s2, d, z, actor_step: bool) -> None:
        c = self.config
        with torch.no_grad():
            a2 = self.head(self.actor_target(s2))
            if c.target_noise > 0:
                bound = c.target_noise_clip * self.scale
                a2 = a2 + torch.clamp(z * c.target_noise * self.scale, -bound, bound)
                if self.bounded:
                    a2 = torch.clamp(a2, -self.scale, self.scale)
            x2 = torch.cat([s2, a2], dim=1)
            q2 = torch.stack([t(x2) for t in self.critic_targets]).min(dim=0).values
            y = r + c.gamma * (1 - d) * q2
        for critic, adam in zip(self.critics, self.critic_adams, strict=True):
            (0.5 * ((y - critic(torch.cat([s, a], dim=1))) ** 2).mean()).backward()
            adam.step(c.grad_clip_norm)
        if not actor_step:
            return
        for p in self.critics[0].parameters():
            p.requires_grad_(False)
        (-self.critics[0](torch.cat([s, self.head(self.actor(s))], dim=1)).mean()).backward()
        for p in self.critics[0].parameters():
            p.requires_grad_(True)
        self.actor_adam.step(c.grad_clip_norm)
        with torch.no_grad():
            for online, target in [(self.actor, self.actor_target), *zip(self.critics, self.critic_targets, strict=True)]:
                for p, t in zip(online.parameters(), target.parameters(), strict=True):
                    t.add_(c.tau * (p - t))


def _relative_gap(engine_row: torch.Tensor, reference: _Net) -> float:
    expected = reference.flat()
    got = engine_row[: len(expected)].double()
    return float((got - expected).abs().max() / expected.abs().max())


def _drive(trainer: PopulationTrainer, references: dict[int, _ReferenceMember]) -> None:
    """UPDATES updates of the engine, and of each member's reference, on the same minibatches,
    smoothing draws and actor steps."""
    gen = torch.Generator().manual_seed(7)
    p, b = trainer.n_members, trainer.batch_size
    for k in range(UPDATES):
        batch = trainer.replay.sample(b, 1000 + k)
        obs, next_obs = features(batch.obs, trainer.observation), features(batch.next_obs, trainer.observation)
        z = torch.randn(p, b, 2, generator=gen) if trainer.settings.smoothing else None
        actor_step = k % trainer.policy_delay == 0
        trainer.update.step(obs, batch.action, batch.reward, next_obs, batch.done, z, actor_step)
        for m, ref in references.items():
            ref.step(*(t[m].double() for t in (obs, batch.action, batch.reward, next_obs, batch.done)), None if z is None else z[m].double(), actor_step)


def _run(engine: str, td3: bool) -> tuple[PopulationTrainer, float, float]:
    """The engine's and the reference's updates: the trainer after them, the largest relative
    gap between the two, and how far the engine's actors moved."""
    trainer = _filled_trainer(engine, td3)
    references = {m: _ReferenceMember(trainer, m) for m in range(trainer.n_members)}
    initial = trainer.nets.actor.clone()
    _drive(trainer, references)
    p, worst = trainer.n_members, 0.0
    for m, ref in references.items():
        rows = [m, p + m] if trainer.twin else [m]
        worst = max(worst, _relative_gap(trainer.nets.actor[m], ref.actor), _relative_gap(trainer.nets.actor_target[m], ref.actor_target))
        for row, critic, target in zip(rows, ref.critics, ref.critic_targets, strict=True):
            worst = max(worst, _relative_gap(trainer.nets.critic[row], critic), _relative_gap(trainer.nets.critic_target[row], target))
    moved = float((trainer.nets.actor - initial).abs().max())
    return trainer, worst, moved


CASES = [pytest.param("torch", None, False, id="torch-ddpg"), pytest.param("torch", None, True, id="torch-td3")]
CASES += [
    pytest.param("native", isa.values[0], td3, marks=isa.marks, id=f"native-{isa.values[0]}-{'td3' if td3 else 'ddpg'}")
    for isa in isa_params() for td3 in (False, True)
]


@pytest.mark.parametrize(("engine", "isa", "td3"), CASES)
def test_the_update_matches_an_independent_float64_reference_over_many_updates(engine, isa, td3, monkeypatch):
    """TD3 with twin critics, smoothing and policy delay 2, so half the updates move only the critics."""
    if isa is not None:
        use_isa(monkeypatch, isa)
    trainer, worst, moved = _run(engine, td3)
    if isa is not None:
        assert trainer.update.isa == isa
    assert worst <= TOLERANCE, worst
    assert moved > 1e-3  # the actors really learned over the updates
    # The test can fail: the same updates with member 0's γ or clip changed in the reference land far outside it.
    for field, value in (("gamma", 0.98), ("grad_clip_norm", 0.5)):
        assert getattr(trainer.configs[0], field) != value
        assert _wrong_setting_gap(engine, td3, field, value) > 10 * TOLERANCE


def _wrong_setting_gap(engine: str, td3: bool, field: str, value: float) -> float:
    """The largest gap of member 0's actor and critic after the updates, with the reference's ``field`` changed."""
    from dataclasses import replace

    trainer = _filled_trainer(engine, td3)
    reference = _ReferenceMember(trainer, 0)
    reference.config = replace(trainer.configs[0], **{field: value})
    _drive(trainer, {0: reference})
    return max(_relative_gap(trainer.nets.actor[0], reference.actor), _relative_gap(trainer.nets.critic[0], reference.critics[0]))


def test_the_engines_are_the_same_update_but_not_the_same_bits():
    """Same update within the tolerance, different roundings: runs of the two engines are different runs."""
    from native_support import WHY_NOT

    if WHY_NOT is not None:
        pytest.skip(f"native engine unavailable: {WHY_NOT}")
    torch_run, _, _ = _run("torch", False)
    native_run, _, _ = _run("native", False)
    gap = float((torch_run.nets.actor - native_run.nets.actor).abs().max() / torch_run.nets.actor.abs().max())
    assert 0 < gap <= 2 * TOLERANCE
    assert not torch.equal(torch_run.nets.critic, native_run.nets.critic)
    assert np.isfinite(gap)
