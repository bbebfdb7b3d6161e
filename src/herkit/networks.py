"""Actor and critics: MLPs of ``hidden_layers`` x ``hidden_size`` ReLU units.

Weights use Xavier-uniform init and zero biases, as Baselines' HER did. The
twin critics are one module with stacked weights, so both run as one batched
matmul per layer (``torch.baddbmm``) instead of two networks.

``forward(..., fused=dtype)`` runs the same network through :mod:`herkit.mlp` (the
learner's CPU path: oneDNN fused linear+ReLU, matmuls in ``dtype``); ``fused=None`` is
plain PyTorch (the policy, CUDA, autocast).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from herkit import mlp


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
        for m in self.net:
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, inputs: torch.Tensor, fused: torch.dtype | None = None) -> torch.Tensor:
        if fused is None:
            return self.max_action * torch.tanh(self.net(inputs))
        linears = [m for m in self.net if isinstance(m, nn.Linear)]
        weights = [m.weight.t().unsqueeze(0) for m in linears]  # (1, in, out) views
        biases = [m.bias.view(1, 1, -1) for m in linears]
        return self.max_action * torch.tanh(mlp.ensemble_mlp(inputs, weights, biases, fused)[0])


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
        widths = [in_dim + action_dim] + [hidden_size] * hidden_layers
        self.hidden = nn.ModuleList(EnsembleLinear(n, a, b) for a, b in zip(widths[:-1], widths[1:], strict=True))
        self.head = EnsembleLinear(n, hidden_size, 1)

    def forward(
        self,
        inputs: torch.Tensor,
        action: torch.Tensor,
        members: slice = slice(None),
        fused: torch.dtype | None = None,
    ) -> torch.Tensor:
        x = torch.cat([inputs, action / self.max_action], dim=-1)
        if fused is not None:
            layers = [*self.hidden, self.head]
            full = members == slice(None)  # slicing anyway would add an autograd node per parameter
            weights = [m.weight if full else m.weight[members] for m in layers]
            biases = [m.bias if full else m.bias[members] for m in layers]
            return mlp.ensemble_mlp(x, weights, biases, fused).squeeze(-1)
        n = len(range(self.n)[members])
        x = x.unsqueeze(0).expand(n, *x.shape)
        for layer in self.hidden:
            x = torch.relu(layer(x, members))
        return self.head(x, members).squeeze(-1)

    def q1(self, inputs: torch.Tensor, action: torch.Tensor, fused: torch.dtype | None = None) -> torch.Tensor:
        """The first critic only, shape (batch,): what the actor maximises (as in TD3)."""
        return self(inputs, action, slice(0, 1), fused)[0]
