"""TorchScript export: a frozen scripted module. ONNX is the recommended format; PyTorch is
deprecating TorchScript, and its warnings are kept off the user's terminal."""

from __future__ import annotations

import io
import warnings

import numpy as np

from ddrive.export.actor import DeployableActor


def build_module(actor: DeployableActor):
    """An ``nn.Module`` state [batch, 3] → physical action [batch, 2]."""
    import torch
    from torch import nn

    class Actor(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.layers = nn.ModuleList()
            for w, b in actor.weights:
                linear = nn.Linear(w.shape[0], w.shape[1])
                with torch.no_grad():
                    linear.weight.copy_(torch.from_numpy(np.ascontiguousarray(w.T)))
                    linear.bias.copy_(torch.from_numpy(b))
                self.layers.append(linear)
            self.bounded = actor.bounded
            self.sincos = actor.sincos
            limit = actor.limits if actor.bounded else np.ones(2, dtype=np.float32)
            self.register_buffer("limit", torch.from_numpy(limit.astype(np.float32)))

        def forward(self, state: torch.Tensor) -> torch.Tensor:
            h = state
            if self.sincos:
                theta = state[:, :1]
                h = torch.cat([torch.sin(theta), torch.cos(theta), state[:, 1:]], dim=1)
            n = len(self.layers)
            for i, layer in enumerate(self.layers):
                h = layer(h)
                if i < n - 1:
                    h = torch.relu(h)
            if self.bounded:
                h = torch.minimum(torch.maximum(self.limit * torch.tanh(h), -self.limit), self.limit)
            return h

    return Actor().eval()


def to_bytes(actor: DeployableActor) -> bytes:
    import torch

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scripted = torch.jit.freeze(torch.jit.script(build_module(actor)))
        buffer = io.BytesIO()
        torch.jit.save(scripted, buffer)
    return buffer.getvalue()


class TorchScriptPolicy:
    def __init__(self, data: bytes) -> None:
        import torch

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self.module = torch.jit.load(io.BytesIO(data))

    def __call__(self, states: np.ndarray) -> np.ndarray:
        import torch

        with torch.no_grad():
            return self.module(torch.from_numpy(np.asarray(states, dtype=np.float32))).double().numpy()


Policy = TorchScriptPolicy
