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
    """pi(input) = max_action * tanh(MLP(input)): the deterministic policy of DDPG and TD3."""

    kind = "deterministic"  # the name a registry entry and a saved policy give this actor
    stochastic = False  # whether it has a distribution to sample (``distribution``)

    def __init__(
        self,
        in_dim: int,
        action_dim: int,
        hidden_size: int,
        hidden_layers: int,
        max_action: float,
        outputs: int = 1,
        init: str = "xavier",
    ) -> None:
        """``outputs``: values per action dimension the MLP produces (a Gaussian actor: mean and log std);
        ``init``: xavier (Baselines: Xavier-uniform weights, zero biases) or torch (nn.Linear's own)."""
        super().__init__()
        layers: list[nn.Module] = []
        width = in_dim
        for _ in range(hidden_layers):
            layers += [nn.Linear(width, hidden_size), nn.ReLU()]
            width = hidden_size
        layers.append(nn.Linear(width, outputs * action_dim))
        self.net = nn.Sequential(*layers)
        self.max_action, self.action_dim = max_action, action_dim
        self.fp32_ends = False
        for m in self.net:
            if isinstance(m, nn.Linear) and init == "xavier":
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)

    def raw(self, inputs: torch.Tensor) -> torch.Tensor:
        """The MLP's output, before any squashing."""
        if not (self.fp32_ends and torch.is_autocast_enabled(inputs.device.type)):
            return self.net(inputs)
        first, *middle, last = self.net
        x, fp32 = _fp32(inputs)
        with fp32:
            x = first(x)
        for m in middle:  # ReLU, then the hidden-to-hidden layers in bf16
            x = m(x)
        x, fp32 = _fp32(x)
        with fp32:
            return last(x)

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        return self.max_action * torch.tanh(self.raw(inputs))


LOG_STD_RANGE = (-20.0, 2.0)  # as SB3's SAC


class GaussianActor(Actor):
    """The tanh-squashed Gaussian policy of SAC and TQC: the MLP gives the mean and log std of u,
    the action is max_action * tanh(u); ``forward`` is the deterministic action max_action * tanh(mean)."""

    kind = "gaussian"
    stochastic = True

    def __init__(
        self,
        in_dim: int,
        action_dim: int,
        hidden_size: int,
        hidden_layers: int,
        max_action: float,
        init: str = "xavier",
    ) -> None:
        super().__init__(in_dim, action_dim, hidden_size, hidden_layers, max_action, outputs=2, init=init)

    def distribution(self, inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean, log std) of the pre-squash Gaussian, log std clamped to LOG_STD_RANGE."""
        mean, log_std = self.raw(inputs).float().chunk(2, dim=-1)
        return mean, log_std.clamp(*LOG_STD_RANGE)

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        return self.max_action * torch.tanh(self.distribution(inputs)[0])


ACTORS: dict[str, type[Actor]] = {cls.kind: cls for cls in (Actor, GaussianActor)}


class EnsembleLinear(nn.Module):
    """``n`` independent linear layers applied to ``(n, batch, in)`` in one bmm; ``init`` as the actor's:
    xavier (Xavier-uniform weights, zero biases) or torch (nn.Linear's: both uniform in +-1/sqrt(in))."""

    def __init__(self, n: int, in_dim: int, out_dim: int, init: str = "xavier") -> None:
        super().__init__()
        xavier = init == "xavier"
        bound = math.sqrt(6.0 / (in_dim + out_dim)) if xavier else 1.0 / math.sqrt(in_dim)  # per member
        self.weight = nn.Parameter(torch.empty(n, in_dim, out_dim).uniform_(-bound, bound))
        bias = torch.zeros(n, 1, out_dim) if xavier else torch.empty(n, 1, out_dim).uniform_(-bound, bound)
        self.bias = nn.Parameter(bias)

    def forward(self, x: torch.Tensor, members: slice = slice(None)) -> torch.Tensor:
        return torch.baddbmm(self.bias[members], x, self.weight[members])


class Critics(nn.Module):
    """``n`` critics Q_i(input, action / max_action); forward returns shape (n, batch), or (n, batch,
    outputs) with several outputs per critic (TQC's quantiles)."""

    def __init__(
        self,
        in_dim: int,
        action_dim: int,
        hidden_size: int,
        hidden_layers: int,
        max_action: float,
        n: int,
        outputs: int = 1,
        init: str = "xavier",
    ) -> None:
        super().__init__()
        self.n, self.max_action, self.outputs = n, max_action, outputs
        self.fp32_ends = False
        widths = [in_dim + action_dim] + [hidden_size] * hidden_layers
        pairs = zip(widths[:-1], widths[1:], strict=True)
        self.hidden = nn.ModuleList(EnsembleLinear(n, a, b, init) for a, b in pairs)
        self.head = EnsembleLinear(n, hidden_size, outputs, init)

    def forward(self, inputs: torch.Tensor, action: torch.Tensor, members: slice = slice(None)) -> torch.Tensor:
        x = torch.cat([inputs, action / self.max_action], dim=-1)
        n = len(range(self.n)[members])
        x = x.unsqueeze(0).expand(n, *x.shape)
        if not (self.fp32_ends and torch.is_autocast_enabled(x.device.type)):
            for layer in self.hidden:
                x = torch.relu(layer(x, members))
            return self._out(self.head(x, members))
        first, *middle = self.hidden
        x, fp32 = _fp32(x)
        with fp32:
            x = torch.relu(first(x, members))
        for layer in middle:
            x = torch.relu(layer(x, members))
        x, fp32 = _fp32(x)
        with fp32:
            return self._out(self.head(x, members))

    def _out(self, y: torch.Tensor) -> torch.Tensor:
        return y.squeeze(-1) if self.outputs == 1 else y

    def q1(self, inputs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The first critic only, shape (batch,): what the actor maximises (as in TD3)."""
        return self(inputs, action, slice(0, 1))[0]
