"""Stacked multilayer perceptrons: P independent networks held as one flat tensor [P, n_params].

Each member's layers are ``W_l`` of shape [in, out] and ``b_l`` of shape [out] (Keras
``Dense`` layout), laid out one after another in its row of the flat tensor. Forward and
backward passes are written by hand with ``torch.baddbmm`` / ``torch.bmm`` over the member
axis, so one call does the work of P networks and gradients land directly in a flat
tensor that a flat Adam step and a per-member norm clip can use.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np
import torch

from ddrive import rng

ROW_ALIGN = 64


@dataclass(frozen=True)
class MLPLayout:
    """Layer sizes, e.g. (3, 16, 16, 16, 2): ReLU between layers, the output layer linear."""

    sizes: tuple[int, ...]

    @cached_property
    def slices(self) -> list[tuple[slice, slice]]:
        """For each layer, the columns of W and of b in the flat row."""
        out, offset = [], 0
        for fan_in, fan_out in zip(self.sizes[:-1], self.sizes[1:], strict=True):
            w = slice(offset, offset + fan_in * fan_out)
            offset += fan_in * fan_out
            out.append((w, slice(offset, offset + fan_out)))
            offset += fan_out
        return out

    @property
    def n_weights(self) -> int:
        """Weights and biases of one member."""
        return self.slices[-1][1].stop

    @property
    def n_params(self) -> int:
        """The flat row length: the weights, zero-padded to a multiple of ROW_ALIGN.

        Aligned rows make every member's elements take the same vectorised path in
        elementwise kernels (fused Adam, lerp), so a member's numbers do not depend on
        where its row sits in the population.
        """
        return -(-self.n_weights // ROW_ALIGN) * ROW_ALIGN

    @property
    def n_layers(self) -> int:
        return len(self.sizes) - 1

    def layers(self, flat: torch.Tensor) -> Layers:
        """Views (W [P, in, out], b [P, 1, out], Wᵀ [P, out, in]) into a flat [P, n_params] tensor."""
        p = flat.shape[0]
        views = []
        for (w, b), fan_in, fan_out in zip(self.slices, self.sizes[:-1], self.sizes[1:], strict=True):
            weight = flat[:, w].view(p, fan_in, fan_out)
            views.append(Layer(weight, flat[:, b].view(p, 1, fan_out), weight.transpose(1, 2)))
        return views

    def glorot_uniform(self, seeds: list[int], stream: str) -> torch.Tensor:
        """Keras' default init for each member from its own stream: W ~ U(±sqrt(6/(in+out))), b = 0."""
        u = rng.uniforms(rng.stream_keys(seeds, stream), 0, self.n_params)
        flat = np.zeros((len(seeds), self.n_params))
        for (w, _), fan_in, fan_out in zip(self.slices, self.sizes[:-1], self.sizes[1:], strict=True):
            limit = np.sqrt(6.0 / (fan_in + fan_out))
            flat[:, w] = (2.0 * u[:, w] - 1.0) * limit
        return torch.from_numpy(flat.astype(np.float32))

    def to_named_arrays(self, flat_row: torch.Tensor, prefix: str = "") -> dict[str, np.ndarray]:
        """One member's weights as {"l0.weight": [in, out], "l0.bias": [out], …}."""
        out = {}
        for i, ((w, b), fan_in, fan_out) in enumerate(zip(self.slices, self.sizes[:-1], self.sizes[1:], strict=True)):
            out[f"{prefix}l{i}.weight"] = flat_row[w].reshape(fan_in, fan_out).numpy().copy()
            out[f"{prefix}l{i}.bias"] = flat_row[b].numpy().copy()
        return out

    def from_named_arrays(self, arrays: dict[str, np.ndarray], prefix: str = "") -> torch.Tensor:
        """The inverse of ``to_named_arrays``: a flat row [n_params]."""
        row = torch.zeros(self.n_params)
        for i, (w, b) in enumerate(self.slices):
            row[w] = torch.as_tensor(arrays[f"{prefix}l{i}.weight"]).reshape(-1)
            row[b] = torch.as_tensor(arrays[f"{prefix}l{i}.bias"]).reshape(-1)
        return row


@dataclass
class ForwardCache:
    """What the backward pass needs: each layer's input and each hidden pre-activation's ReLU output."""

    inputs: list[torch.Tensor]


class Layer(NamedTuple):
    """Views of one layer of every member in a flat tensor; the transposed view is made once,
    because the passes below use it every step."""

    w: torch.Tensor
    b: torch.Tensor
    w_t: torch.Tensor


Layers = list[Layer]
"""The layer views of a flat tensor, from ``MLPLayout.layers``."""


def forward(layers: Layers, x: torch.Tensor, keep: bool = False) -> tuple[torch.Tensor, ForwardCache | None]:
    """x [P, B, in] → linear output [P, B, out]; with ``keep`` also the cache for ``backward``."""
    h = x
    inputs = []
    for i, layer in enumerate(layers):
        if keep:
            inputs.append(h)
        z = _affine(h, layer)
        h = torch.relu_(z) if i < len(layers) - 1 else z
    return h, (ForwardCache(inputs) if keep else None)


def layers_padding(layers: Layers) -> int:
    """The zero padding at the end of each flat row behind these layer views."""
    n_weights = sum(fan_in * fan_out + fan_out for _, fan_in, fan_out in (layer.w.shape for layer in layers))
    return -(-n_weights // ROW_ALIGN) * ROW_ALIGN - n_weights


def _affine(h: torch.Tensor, layer: Layer) -> torch.Tensor:
    """h·W + b per member. A single output column goes through multiply-and-sum: batched
    matrix-vector products round differently with the number of members, and a member must
    compute the same numbers in any population."""
    if layer.w.shape[2] == 1:
        return (h * layer.w_t).sum(dim=-1, keepdim=True).add_(layer.b)
    return _bmm(h, layer.w).add_(layer.b)


def _bmm(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``torch.bmm``, computed in one thread for a batch of one matrix.

    torch hands a batch of several matrices to MKL's batched gemm, which computes each matrix
    in one thread; a batch of one goes to a plain gemm, which MKL splits over the threads, and
    how it splits the rows changes the rounding (AVX2, 2 threads: results of 5 to 10 rows,
    such as the critic's first weight gradient). A population of one, or a member alone, must
    compute what a member of a larger population computes, whatever ``torch.get_num_threads()``.
    """
    threads = torch.get_num_threads() if a.shape[0] == 1 else 1
    if threads == 1:
        return torch.bmm(a, b)
    torch.set_num_threads(1)
    try:
        return torch.bmm(a, b)
    finally:
        torch.set_num_threads(threads)


def backward(
    layers: Layers, cache: ForwardCache, grad_out: torch.Tensor, want_params: bool = True, want_input: bool = False
) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """Gradients of a loss whose gradient w.r.t. the output is ``grad_out`` [P, B, out].

    Returns (grad of the flat parameters [P, n_params] in the layout's order, or None;
    grad of the input [P, B, in], or None).
    """
    p = grad_out.shape[0]
    grads: list[torch.Tensor] = []
    g = grad_out
    for i in range(len(layers) - 1, -1, -1):
        w_t = layers[i].w_t
        h_in = cache.inputs[i]
        narrow = w_t.shape[1] == 1
        if want_params:
            grads.append(g.sum(dim=1).reshape(p, -1))
            weight_grad = (h_in * g).sum(dim=1) if narrow else _bmm(h_in.transpose(1, 2), g)
            grads.append(weight_grad.reshape(p, -1))
        if i > 0 or want_input:
            g = g * w_t if narrow else _bmm(g, w_t)
            if i > 0:  # through the ReLU, in place: g is a fresh product
                g = torch.ops.aten.threshold_backward.grad_input(g, h_in, 0, grad_input=g)
    grad_params = None
    if want_params:
        grads.reverse()
        padding = layers_padding(layers)
        if padding:
            grads.append(grad_out.new_zeros(p, padding))
        grad_params = torch.cat(grads, dim=1)
    return grad_params, (g if want_input else None)
