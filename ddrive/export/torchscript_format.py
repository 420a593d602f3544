"""TorchScript export: a frozen scripted module. ONNX is the recommended format; PyTorch is
deprecating TorchScript, and its warnings are kept off the user's terminal."""

from __future__ import annotations

import io
import warnings

import numpy as np

from ddrive.export.actor import PI, PI_FLOAT32, TWO_PI, DeployableActor

METADATA_FILE = "ddrive.json"
"""The extra file inside the archive with the model's metadata and contract
(``torch.jit.load(path, _extra_files={"ddrive.json": ""})``)."""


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
            self.pi, self.two_pi, self.pi_float32 = PI, TWO_PI, PI_FLOAT32
            limit = actor.limits if actor.bounded else np.ones(2, dtype=np.float32)
            self.limit = torch.from_numpy(limit.astype(np.float32))  # a constant once frozen

        def wrapped_heading(self, state: torch.Tensor) -> torch.Tensor:
            """θ wrapped in float64, as ddrive.export.actor.wrap_heading does."""
            theta = state[:, :1].double()
            folded = theta - self.two_pi * torch.floor((theta + self.pi) / self.two_pi)
            return torch.where(torch.abs(theta) > self.pi_float32, folded, theta).float()

        def network(self, theta: torch.Tensor, rest: torch.Tensor) -> torch.Tensor:
            """The layers from the heading and the other inputs, then the bound."""
            h = torch.cat([torch.sin(theta), torch.cos(theta), rest], dim=1) if self.sincos else torch.cat([theta, rest], dim=1)
            n = len(self.layers)
            for i, layer in enumerate(self.layers):
                h = layer(h)
                if i < n - 1:
                    h = torch.relu(h)
            if self.bounded:
                h = torch.minimum(torch.maximum(self.limit * torch.tanh(h), -self.limit), self.limit)
            return h

        def forward(self, state: torch.Tensor) -> torch.Tensor:
            return self.network(self.wrapped_heading(state), state[:, 1:])

    if not actor.last_actions:
        return Actor().eval()

    class ActorWithLastActions(Actor):
        """The same network taking [θ, x, y, last actions …]: the last actions divided by their scale."""

        def __init__(self) -> None:
            super().__init__()
            self.last_scale = torch.from_numpy(np.tile(actor.last_action_scale, actor.last_actions).astype(np.float32))

        def forward(self, state: torch.Tensor) -> torch.Tensor:
            rest = torch.cat([state[:, 1:3], state[:, 3:] / self.last_scale], dim=1)
            return self.network(self.wrapped_heading(state), rest)

    return ActorWithLastActions().eval()


def to_bytes(actor: DeployableActor, extra_metadata: dict[str, str] | None = None) -> bytes:
    import json

    import torch

    metadata = actor.metadata | {"contract": actor.contract()} | (extra_metadata or {})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scripted = torch.jit.freeze(torch.jit.script(build_module(actor)))
        buffer = io.BytesIO()
        torch.jit.save(scripted, buffer, _extra_files={METADATA_FILE: json.dumps(metadata, sort_keys=True)})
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
