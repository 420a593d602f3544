"""One gradient step of every member of a population: the ``Update`` interface and its torch engine.

The trainer owns the loop: it samples each member's minibatch, computes the networks' input
features, draws TD3's smoothing noise and decides whether this is an actor step (every
``policy_delay``-th update). An ``Update`` then does the arithmetic of SPEC §3 for every member:

    y  = r + γ·(1 − done)·min_k Q'_k(s', clip(μ'(s') + ε))     (one critic and ε = 0 for DDPG)
    critic(s): minimise 0.5·mean((y − Q_k(s, a))²), norm clip, Keras Adam
    on actor steps: maximise mean Q_1(s, μ(s)) under the updated first critic, norm clip,
    Keras Adam, then θ' ← θ' + τ·(θ − θ') for the actor and every critic

Each engine builds one for a population, once (``ddrive.learn.engines``): ``TorchUpdate`` here,
batched over the member axis, or ``ddrive.learn.native.ddpg_update.NativeUpdate``, each member's
whole step in C. ``ddrive.learn.engines`` also declares what each supports and what "the same"
means between them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np
import torch

from ddrive.learn.networks import Layers, MLPLayout, backward, forward
from ddrive.learn.optim import AdamState, adam_step_, clip_grad_norm_
from ddrive.learn.policy import ActorHead, features
from ddrive.learn.replay import ACTION_DIM, ReplayMemory

if TYPE_CHECKING:
    from ddrive.learn.config import TrainConfig


@dataclass
class Networks:
    """Online and target parameters and Adam states, all flat [P, n] (the critics [2P, n] with
    TD3's twin critics: critic 2 of member m is row P + m), with cached layer views."""

    actor_layout: MLPLayout
    critic_layout: MLPLayout
    actor: torch.Tensor
    critic: torch.Tensor
    actor_target: torch.Tensor
    critic_target: torch.Tensor
    actor_adam: AdamState
    critic_adam: AdamState

    def __post_init__(self) -> None:
        # Views stay valid: every update below is in place.
        self.actor_layers = self.actor_layout.layers(self.actor)
        self.critic_layers = self.critic_layout.layers(self.critic)
        self.actor_target_layers = self.actor_layout.layers(self.actor_target)
        self.critic_target_layers = self.critic_layout.layers(self.critic_target)


def _column(values: list[float], *shape: int) -> torch.Tensor:
    return torch.tensor(np.asarray(values, dtype=np.float32)).reshape(len(values), *shape)


@dataclass(frozen=True)
class UpdateSettings:
    """What an update needs of the members' configs: per-member tensors, shared scalars."""

    n_members: int
    batch_size: int
    feature_dim: int
    gamma: torch.Tensor
    """[P, 1, 1]"""
    tau: torch.Tensor
    """[P, 1]"""
    clip: torch.Tensor
    """[P, 1]: the gradient-norm bound of each network of the member."""
    target_noise: torch.Tensor
    """[P, 1, 1]: TD3's smoothing σ, a fraction of each action's scale."""
    target_noise_clip: torch.Tensor
    """[P, 1, 1]"""
    twin: bool
    smoothing: bool
    actor_lr: float
    critic_lr: float
    eps: float

    @classmethod
    def of(cls, configs: list[TrainConfig], feature_dim: int) -> UpdateSettings:
        first = configs[0]
        return cls(
            n_members=len(configs), batch_size=first.batch_size, feature_dim=feature_dim,
            gamma=_column([c.gamma for c in configs], 1, 1), tau=_column([c.tau for c in configs], 1),
            clip=_column([c.grad_clip_norm for c in configs], 1),
            target_noise=_column([c.target_noise for c in configs], 1, 1), target_noise_clip=_column([c.target_noise_clip for c in configs], 1, 1),
            twin=first.twin_critics, smoothing=any(c.target_noise > 0 for c in configs),
            actor_lr=first.actor_lr, critic_lr=first.critic_lr, eps=first.adam_epsilon,
        )


class Update(Protocol):
    """One gradient step of every member; see the module docstring."""

    def step(
        self, obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor, next_obs: torch.Tensor, done: torch.Tensor,
        smoothing_noise: torch.Tensor | None, actor_step: bool,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Inputs [P, B, k] (features, actions, rewards, next features, done flags); the smoothing
        draws [P, B, 2] when any member smooths. Returns the critic losses [P] (the mean of the
        twins) and, on actor steps, the actor losses [P] (−mean Q), else None."""
        ...

    def step_on_replay(
        self, replay: ReplayMemory, rows: np.ndarray, observation: str, smoothing_draws: np.ndarray | None, actor_step: bool
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``step`` on the transitions at ``rows`` of ``replay`` (``ReplayMemory.sample_rows``),
        with the networks' features of ``observation`` and the smoothing draws as float64
        [P, B·2]: what the trainer calls. An engine may read the rows where they lie."""
        ...


def step_on_copied_rows(
    update: Update, replay: ReplayMemory, rows: np.ndarray, observation: str, smoothing_draws: np.ndarray | None, actor_step: bool
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """``Update.step_on_replay`` by copying the minibatch out of the replay first."""
    n_members = replay.data.shape[0]
    batch = replay.batch(rows, len(rows) // n_members)
    smoothing = None
    if smoothing_draws is not None:
        smoothing = torch.from_numpy(smoothing_draws.astype(np.float32)).view(n_members, -1, ACTION_DIM)
    obs, next_obs = features(batch.obs, observation), features(batch.next_obs, observation)
    return update.step(obs, batch.action, batch.reward, next_obs, batch.done, smoothing, actor_step)


class TorchUpdate:
    """The update as batched torch products over the member axis."""

    def __init__(self, nets: Networks, head: ActorHead, settings: UpdateSettings) -> None:
        self.nets, self.head, self.s = nets, head, settings
        p = settings.n_members
        self.critic_tau, self.critic_clip = (torch.cat([settings.tau] * 2), torch.cat([settings.clip] * 2)) if settings.twin else (settings.tau, settings.clip)
        self.q1_layers: Layers = nets.critic_layout.layers(nets.critic[:p]) if settings.twin else nets.critic_layers

    def step(
        self, obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor, next_obs: torch.Tensor, done: torch.Tensor,
        smoothing_noise: torch.Tensor | None, actor_step: bool,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        nets, s = self.nets, self.s
        n = float(s.batch_size)
        with torch.no_grad():
            next_action = self.head(forward(nets.actor_target_layers, next_obs)[0])
            if smoothing_noise is not None:
                next_action = self._smoothed(next_action, smoothing_noise)
            next_q, _ = forward(nets.critic_target_layers, self._both(torch.cat([next_obs, next_action], dim=2)))
            if s.twin:
                next_q = torch.minimum(next_q[: s.n_members], next_q[s.n_members :])
            target = reward + s.gamma * (1.0 - done) * next_q
            q, cache = forward(nets.critic_layers, self._both(torch.cat([obs, action], dim=2)), keep=True)
            error = q - self._both(target)
            assert cache is not None
            critic_grad, _ = backward(nets.critic_layers, cache, error / n)
            assert critic_grad is not None
            clip_grad_norm_(critic_grad, self.critic_clip)
            adam_step_(nets.critic, critic_grad, nets.critic_adam, s.critic_lr, s.eps)
            critic_loss = 0.5 * (error**2).mean(dim=(1, 2))
            if s.twin:
                critic_loss = critic_loss.view(2, s.n_members).mean(dim=0)
            return critic_loss, (self._actor_step(obs) if actor_step else None)

    def step_on_replay(
        self, replay: ReplayMemory, rows: np.ndarray, observation: str, smoothing_draws: np.ndarray | None, actor_step: bool
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        return step_on_copied_rows(self, replay, rows, observation, smoothing_draws, actor_step)

    def _actor_step(self, obs: torch.Tensor) -> torch.Tensor:
        """Maximise mean Q(s, π(s)) under the updated (first) critic, then move the targets."""
        nets, s = self.nets, self.s
        n = float(s.batch_size)
        z, actor_cache = forward(nets.actor_layers, obs, keep=True)
        q_pi, cache = forward(self.q1_layers, torch.cat([obs, self.head(z)], dim=2), keep=True)
        assert cache is not None and actor_cache is not None
        _, grad_input = backward(self.q1_layers, cache, torch.full_like(q_pi, -1.0 / n), want_params=False, want_input=True)
        assert grad_input is not None
        actor_grad, _ = backward(nets.actor_layers, actor_cache, self.head.backward(z, grad_input[..., s.feature_dim :]))
        assert actor_grad is not None
        clip_grad_norm_(actor_grad, s.clip)
        adam_step_(nets.actor, actor_grad, nets.actor_adam, s.actor_lr, s.eps)
        nets.actor_target.lerp_(nets.actor, s.tau)
        nets.critic_target.lerp_(nets.critic, self.critic_tau)
        return -q_pi.mean(dim=(1, 2))

    def _both(self, x: torch.Tensor) -> torch.Tensor:
        """The critics' input: ``x`` [P, …] for one critic, stacked twice [2P, …] for twins."""
        return torch.cat([x, x]) if self.s.twin else x

    def _smoothed(self, action: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """TD3's target-policy smoothing: clipped Gaussian noise ``z`` in units of each action's
        scale; bounded actions stay inside their limits."""
        scale = self.head.scale
        bound = self.s.target_noise_clip * scale
        noisy = action + torch.maximum(torch.minimum(z * self.s.target_noise * scale, bound), -bound)
        if not self.head.any_bounded:
            return noisy
        return torch.where(self.head.bounded, torch.maximum(torch.minimum(noisy, scale), -scale), noisy)
