"""Actor and critics: MLPs of ``hidden_layers`` x ``hidden_size`` ReLU units.

Weights use Xavier-uniform init and zero biases, as Baselines' HER did. The
twin critics are one module with stacked weights, so both run as one batched
matmul per layer (``torch.baddbmm``) instead of two networks.

Under bf16 autocast every layer computes in bf16; with ``fp32_ends`` set (the learner's
``precision = "bf16-hidden"``) the first and the last layer compute in fp32, so the normalised
inputs and the outputs (Q ~ -5 would be rounded to steps of ~0.03 in bf16) keep full precision
and only the hidden-to-hidden matmuls, most of the work, run in bf16.
"""

from __future__ import annotations

import math

import torch
from torch import nn


def _fp32(x: torch.Tensor) -> tuple[torch.Tensor, torch.autocast]:
    """``x`` in fp32 and a context that computes in fp32 inside an autocast region."""
    return x.float(), torch.autocast(x.device.type, enabled=False)


class Actor(nn.Module):
    """pi(input) = max_action * tanh(MLP(input))."""

    def __init__(self, in_dim: int, action_dim: int, hidden_size: int, hidden_layers: int, max_action: float) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = in_dim
        for _ in range(hidden_layers):
            layers += [nn.Linear(width, hidden_size), nn.ReLU()]
            width = hidden_size
        layers.append(nn.Linear(width, action_dim))
        self.net = nn.Sequential(*layers)
        self.max_action = max_action
        self.fp32_ends = False
        for m in self.net:
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        if not (self.fp32_ends and torch.is_autocast_enabled(inputs.device.type)):
            return self.max_action * torch.tanh(self.net(inputs))
        first, *middle, last = self.net
        x, fp32 = _fp32(inputs)
        with fp32:
            x = first(x)
        for m in middle:  # ReLU, then the hidden-to-hidden layers in bf16
            x = m(x)
        x, fp32 = _fp32(x)
        with fp32:
            return self.max_action * torch.tanh(last(x))


class EnsembleLinear(nn.Module):
    """``n`` independent linear layers applied to ``(n, batch, in)`` in one bmm."""

    def __init__(self, n: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        bound = math.sqrt(6.0 / (in_dim + out_dim))  # Xavier uniform per member
        self.weight = nn.Parameter(torch.empty(n, in_dim, out_dim).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.zeros(n, 1, out_dim))

    def forward(self, x: torch.Tensor, members: slice = slice(None)) -> torch.Tensor:
        return torch.baddbmm(self.bias[members], x, self.weight[members])


class Critics(nn.Module):
    """``n`` critics Q_i(input, action / max_action); forward returns shape (n, batch)."""

    def __init__(
        self, in_dim: int, action_dim: int, hidden_size: int, hidden_layers: int, max_action: float, n: int
    ) -> None:
        super().__init__()
        self.n, self.max_action = n, max_action
        self.fp32_ends = False
        widths = [in_dim + action_dim] + [hidden_size] * hidden_layers
        self.hidden = nn.ModuleList(EnsembleLinear(n, a, b) for a, b in zip(widths[:-1], widths[1:], strict=True))
        self.head = EnsembleLinear(n, hidden_size, 1)

    def forward(self, inputs: torch.Tensor, action: torch.Tensor, members: slice = slice(None)) -> torch.Tensor:
        x = torch.cat([inputs, action / self.max_action], dim=-1)
        n = len(range(self.n)[members])
        x = x.unsqueeze(0).expand(n, *x.shape)
        if not (self.fp32_ends and torch.is_autocast_enabled(x.device.type)):
            for layer in self.hidden:
                x = torch.relu(layer(x, members))
            return self.head(x, members).squeeze(-1)
        first, *middle = self.hidden
        x, fp32 = _fp32(x)
        with fp32:
            x = torch.relu(first(x, members))
        for layer in middle:
            x = torch.relu(layer(x, members))
        x, fp32 = _fp32(x)
        with fp32:
            return self.head(x, members).squeeze(-1)

    def q1(self, inputs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The first critic only, shape (batch,): what the actor maximises (as in TD3)."""
        return self(inputs, action, slice(0, 1))[0]
