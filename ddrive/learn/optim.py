"""Adam in the Keras form and per-member gradient-norm clipping, over flat [P, n] tensors.

Adam is elementwise, so one update over stacked parameters acts as P independent
optimisers; the norm for clipping is taken per member (per row).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

BETA1 = 0.9
BETA2 = 0.999


def clip_grad_norm_(grad: torch.Tensor, max_norm: torch.Tensor) -> torch.Tensor:
    """Scale each row of ``grad`` [P, n] to norm at most ``max_norm`` [P, 1], as ``clip_grad_norm_`` does.

    Returns the norms before clipping [P, 1].
    """
    norm = torch.linalg.vector_norm(grad, dim=1, keepdim=True)
    grad.mul_(torch.clamp(max_norm / (norm + 1e-6), max=1.0))
    return norm


@dataclass
class AdamState:
    """First and second moments [P, n] and the shared step count."""

    m: torch.Tensor
    v: torch.Tensor
    t: int = 0

    @classmethod
    def zeros_like(cls, params: torch.Tensor) -> AdamState:
        return cls(torch.zeros_like(params), torch.zeros_like(params), 0)


def adam_step_(params: torch.Tensor, grad: torch.Tensor, state: AdamState, lr: float, eps: float) -> None:
    """One Keras Adam step in place: ``p ← p − lr·sqrt(1−β₂ᵗ)/(1−β₁ᵗ) · m / (sqrt(v) + ε)``.

    That is torch's Adam with ``ε' = ε / sqrt(1−β₂ᵗ)``, so the step runs in torch's fused
    single-pass kernel where it exists.
    """
    state.t += 1
    bias2 = 1 - BETA2**state.t
    if _FUSED_ADAM is not None:
        step = torch.tensor(float(state.t))
        _FUSED_ADAM(
            [params], [grad], [state.m], [state.v], [], [step],
            lr=lr, beta1=BETA1, beta2=BETA2, weight_decay=0.0, eps=eps / bias2**0.5, amsgrad=False, maximize=False,
        )
        return
    state.m.mul_(BETA1).add_(grad, alpha=1 - BETA1)
    state.v.mul_(BETA2).addcmul_(grad, grad, value=1 - BETA2)
    denom = state.v.sqrt().add_(eps)
    params.addcdiv_(state.m, denom, value=-lr * bias2**0.5 / (1 - BETA1**state.t))


_FUSED_ADAM = getattr(torch, "_fused_adam_", None)
