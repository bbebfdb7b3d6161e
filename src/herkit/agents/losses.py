"""Pure loss and target functions of the learner (tensors in, tensors out)."""

from __future__ import annotations

import math
from typing import Any, cast

import torch
import torch.nn.functional as F


def smoothed_target_action(
    next_action: torch.Tensor,
    noise_std: float,
    noise_clip: float,
    max_action: float,
    generator: torch.Generator | None,
    dims_mask: torch.Tensor | None = None,
) -> torch.Tensor:
    """TD3 target policy smoothing: a' = clip(pi'(s') + clip(N(0, std), -c, c), -max, max).

    The noise is in units of max_action, as in the TD3 paper. ``noise_std == 0``
    (DDPG) returns the action unchanged and draws no random numbers. ``dims_mask`` (1.0 / 0.0 per
    action dimension) keeps the noise off the dimensions it zeroes; the draws are the same either way.
    """
    if noise_std == 0.0:
        return next_action
    noise = torch.randn(next_action.shape, generator=generator, device=next_action.device, dtype=next_action.dtype)
    noise = (noise * noise_std).clamp(-noise_clip, noise_clip) * max_action
    if dims_mask is not None:
        noise = noise * dims_mask.to(noise.dtype)
    return (next_action + noise).clamp(-max_action, max_action)


def critic_target(
    reward: torch.Tensor,
    next_q: torch.Tensor,
    gamma: float,
    clip_range: tuple[float, float] | None,
    terminal: torch.Tensor | None = None,
) -> torch.Tensor:
    """y = clip(r + gamma * (1 - terminal) * min_i Q'_i(s', a'), lo, hi); next_q has shape (n_critics, batch).

    ``terminal`` (1.0 where the env terminated the episode after this transition: nothing to
    bootstrap from) is None for envs whose episodes are only ever cut off by the time limit (Fetch).
    """
    bootstrap = next_q.min(dim=0).values
    if terminal is not None:
        bootstrap = bootstrap * (1.0 - terminal)
    y = reward + gamma * bootstrap
    if clip_range is not None:
        y = y.clamp(clip_range[0], clip_range[1])
    return y


def n_step_weights(n: int, mix: str, lam: float) -> torch.Tensor:
    """The weights (n,) of the 1..n-step returns in a multi-step target, summing to 1.

    lambda: lambda^(k-1) / sum_j lambda^(j-1) (MHER(lambda), Yang et al. 2021; lambda = 0 is the
    one-step target, 1 the plain mean); last: all weight on the n-step return (the uncorrected one)."""
    if mix == "last":
        weights = torch.zeros(n, dtype=torch.float64)
        weights[-1] = 1.0
    elif mix == "lambda":
        weights = torch.tensor([lam**k for k in range(n)], dtype=torch.float64)
    else:
        raise ValueError(f"unknown n_step_mix {mix!r}")
    return (weights / weights.sum()).float()


def n_step_target(
    reward: torch.Tensor,
    bootstrap: torch.Tensor,
    steps: torch.Tensor,
    terminal: torch.Tensor,
    weights: torch.Tensor,
    gamma: float,
    clip_range: tuple[float, float] | None,
) -> torch.Tensor:
    """y = clip(sum_k w_k G_k, lo, hi) with the k-step return, for k' = min(k, m),
    G_k = sum_{i < k'} gamma^i r_{t+i} + gamma^k' (1 - terminal [k' = m]) V'(s_{t+k'}).

    ``reward`` (batch, n): 0 past the window's m = ``steps`` (batch,) steps; ``bootstrap`` (batch, n) or
    (batch, n, K) (TQC's atoms): V' at s_{t + min(k, m)} for k = 1 .. n; ``terminal`` (batch,) float:
    nothing to bootstrap from at s_{t+m}. A k past the window repeats the m-step return with its own
    weight, as MHER's code does. With n = 1 this is :func:`critic_target` of one critic's value."""
    n = reward.shape[1]
    discount = gamma ** torch.arange(n, device=reward.device, dtype=reward.dtype)
    partial = (reward * discount).cumsum(dim=1)  # k-step sums: zeros past m keep them at the m-step sum
    k = torch.minimum(torch.arange(1, n + 1, device=reward.device)[None, :], steps[:, None])
    alive = 1.0 - terminal[:, None] * (k == steps[:, None]).to(reward.dtype)
    scale = gamma ** k.to(reward.dtype) * alive
    if bootstrap.dim() == 3:
        returns = partial.unsqueeze(-1) + scale.unsqueeze(-1) * bootstrap
        y = (returns * weights.to(returns.dtype)[None, :, None]).sum(dim=1)
    else:
        y = ((partial + scale * bootstrap) * weights.to(reward.dtype)[None, :]).sum(dim=1)
    if clip_range is not None:
        y = y.clamp(clip_range[0], clip_range[1])
    return y


def critic_loss(q: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean squared TD error over critics and batch; q is (n_critics, batch)."""
    return (q - target.unsqueeze(0)).square().mean()


def actor_loss(q_pi: torch.Tensor, action: torch.Tensor, max_action: float, action_l2: float) -> torch.Tensor:
    """-mean Q(s, pi(s)) + action_l2 * mean((pi(s) / max_action)^2), Baselines' actor loss."""
    return -q_pi.mean() + action_l2 * (action / max_action).square().mean()


def q_filter_mask(q_demo_action: torch.Tensor, q_policy_action: torch.Tensor) -> torch.Tensor:
    """Nair et al.'s Q-filter: True where the critic prefers the demo action, Q(s, a_demo) > Q(s, pi(s))."""
    return q_demo_action > q_policy_action


def bc_loss(policy_action: torch.Tensor, demo_action: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Behaviour cloning: SUM over (masked) demo rows of ||pi(s) - a_demo||^2, as in the paper."""
    per_row = (policy_action - demo_action).square().sum(dim=-1)
    if mask is not None:
        per_row = per_row * mask.to(per_row.dtype)
    return per_row.sum()


# ------------------------------------------------------------------ SAC and TQC
def squashed_gaussian(
    mean: torch.Tensor, log_std: torch.Tensor, noise: torch.Tensor, epsilon: float | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """A reparameterised sample a = tanh(mean + std * noise) in [-1, 1] and its log density.

    log pi(a) = sum_i [log N(u_i; mean_i, std_i) - log(1 - tanh(u_i)^2)], the change of variables of
    the tanh, with log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2 u)) (exact and stable for large |u|).
    With ``epsilon``, SB3's form instead: log(1 - a^2 + epsilon) of the computed action, which stops at
    log(epsilon) per dimension, and has no gradient, once a saturates (tanh rounds to 1 in float32 from
    |u| ~ 9). The density is of the action in [-1, 1], before any scaling by max_action (as SB3's).
    """
    u = mean + log_std.exp() * noise
    gaussian = -0.5 * noise.square() - log_std - 0.5 * math.log(2.0 * math.pi)
    if epsilon is None:
        # the ops in this order: autograd sums u's gradients in the order the graph was built, so
        # building the tanh first changes the last bits of every update (scripts/bitwise_check.py)
        squash = 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
        return torch.tanh(u), (gaussian - squash).sum(dim=-1)
    action = torch.tanh(u)
    return action, (gaussian - torch.log(1.0 - action.square() + epsilon)).sum(dim=-1)


def soft_critic_target(
    reward: torch.Tensor,
    next_value: torch.Tensor,
    next_log_prob: torch.Tensor,
    alpha: torch.Tensor | float,
    gamma: float,
    clip_range: tuple[float, float] | None,
    terminal: torch.Tensor | None = None,
) -> torch.Tensor:
    """y = clip(r + gamma * (1 - terminal) * (V'(s') - alpha * log pi(a'|s')), lo, hi).

    ``next_value``: (batch,) for SAC (the min of the target critics at a' ~ pi(s')), or (batch, K) for
    TQC (its truncated target quantiles); the entropy term and the reward broadcast over K.
    """
    soft = next_value - alpha * (next_log_prob if next_value.dim() == 1 else next_log_prob.unsqueeze(-1))
    if terminal is not None:
        soft = soft * (1.0 - (terminal if soft.dim() == 1 else terminal.unsqueeze(-1)))
    y = (reward if soft.dim() == 1 else reward.unsqueeze(-1)) + gamma * soft
    if clip_range is not None:
        y = y.clamp(clip_range[0], clip_range[1])
    return y


def temperature_loss(log_alpha: torch.Tensor, log_prob: torch.Tensor, target_entropy: float) -> torch.Tensor:
    """-mean(log alpha * (log pi + target entropy)): alpha rises while the policy's entropy
    (-log pi) is below the target, and falls while it is above (SAC's automatic temperature)."""
    return -(log_alpha * (log_prob.detach() + target_entropy)).mean()


def truncated_quantiles(next_quantiles: torch.Tensor, drop_per_critic: int) -> torch.Tensor:
    """TQC's target atoms: all critics' quantiles (n, batch, M) pooled per transition and sorted, less
    the ``drop_per_critic x n`` largest: shape (batch, n (M - drop_per_critic))."""
    n, batch, m = next_quantiles.shape
    pooled = next_quantiles.permute(1, 0, 2).reshape(batch, n * m)
    return pooled.sort(dim=-1).values[:, : n * (m - drop_per_critic)]


def quantile_huber_loss(quantiles: torch.Tensor, targets: torch.Tensor, kappa: float = 1.0) -> torch.Tensor:
    """The quantile regression loss of ``quantiles`` (n, batch, M) at the fractions tau_m = (m + 1/2) / M
    against every target atom (batch, K): mean over critics, transitions, m and atoms of
    |tau_m - 1{delta < 0}| * huber_kappa(delta), delta = target - quantile.

    The targets are constants (TQC's are computed without gradient): the gradient flows to the
    quantiles only. Its (n, batch, M, K) pairs make this TQC's costliest step, so it is one fused
    function with its gradient written out (see ``_QuantileHuber``), not a chain of autograd ops."""
    return cast(torch.Tensor, _QuantileHuber.apply(quantiles, targets.detach(), kappa))


def quantile_huber_loss_autograd(quantiles: torch.Tensor, targets: torch.Tensor, kappa: float = 1.0) -> torch.Tensor:
    """The same loss as a plain chain of autograd ops, straight from its formula: the reference the
    fused version is tested against, and its alternative in benchmarks/update_bench.py."""
    m = quantiles.shape[-1]
    delta = targets[None, :, None, :] - quantiles[..., None]
    abs_delta = delta.abs()
    huber = torch.where(abs_delta <= kappa, 0.5 * delta.square(), kappa * (abs_delta - 0.5 * kappa))
    tau = (torch.arange(m, dtype=quantiles.dtype, device=quantiles.device) + 0.5) / m
    weight = (tau[None, None, :, None] - (delta.detach() < 0).to(quantiles.dtype)).abs()
    return (weight * huber).mean()


class _QuantileHuber(torch.autograd.Function):
    """The quantile Huber loss with its gradient computed in the same pass.

    With c = clamp(delta, -kappa, kappa): huber_kappa(delta) = c (delta - c / 2) and its derivative in
    delta is c; the weight |tau - 1{delta < 0}| is 1/2 + (tau - 1/2) sign(delta) (at delta = 0, where the
    two differ, huber and c are 0). So d loss / d quantile = -sum over atoms of weight * c / count.
    Autograd's version of the same formula keeps ~10 tensors of (n, batch, M, K) alive for its backward;
    this one works through ``CHUNK`` transitions at a time so that the pairs stay in cache: ~14x faster
    at TQC's shapes on 2 CPU cores (benchmarks/update_bench.py; tests/test_sac.py checks the value and
    the gradient against autograd's)."""

    CHUNK = 128

    @staticmethod
    def forward(ctx: Any, quantiles: torch.Tensor, targets: torch.Tensor, kappa: float) -> torch.Tensor:
        m = quantiles.shape[-1]
        tau = (torch.arange(m, device=quantiles.device, dtype=quantiles.dtype) + 0.5) / m
        tau_centred = (tau - 0.5)[:, None]
        count = quantiles.numel() * targets.shape[-1]
        loss = quantiles.new_zeros(())
        grad_quantiles = torch.empty_like(quantiles)
        for start in range(0, quantiles.shape[1], _QuantileHuber.CHUNK):
            rows = slice(start, start + _QuantileHuber.CHUNK)
            delta = targets[None, rows, None, :] - quantiles[:, rows, :, None]  # (n, rows, M, K)
            clipped = delta.clamp(-kappa, kappa)
            weight = delta.sign().mul_(tau_centred).add_(0.5)
            huber = delta.sub_(clipped, alpha=0.5).mul_(clipped)  # in place: delta is not needed again
            # summed per row first: a reduction of the whole chunk splits over threads, and its
            # float rounding would then depend on the thread count (herkit.runtime.threads)
            loss += huber.mul_(weight).sum(dim=(-2, -1)).sum()
            grad_quantiles[:, rows] = weight.mul_(clipped).sum(dim=-1)
        ctx.save_for_backward(grad_quantiles.div_(-count))
        return loss / count

    @staticmethod
    def backward(ctx: Any, grad_loss: torch.Tensor) -> tuple[torch.Tensor, None, None]:
        (grad_quantiles,) = ctx.saved_tensors
        return grad_loss * grad_quantiles, None, None
