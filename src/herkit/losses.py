"""Pure loss and target functions of the learner (tensors in, tensors out)."""

from __future__ import annotations

import torch


def smoothed_target_action(
    next_action: torch.Tensor,
    noise_std: float,
    noise_clip: float,
    max_action: float,
    generator: torch.Generator | None,
) -> torch.Tensor:
    """TD3 target policy smoothing: a' = clip(pi'(s') + clip(N(0, std), -c, c), -max, max).

    The noise is in units of max_action, as in the TD3 paper. ``noise_std == 0``
    (DDPG) returns the action unchanged and draws no random numbers.
    """
    if noise_std == 0.0:
        return next_action
    noise = torch.randn(next_action.shape, generator=generator, device=next_action.device, dtype=next_action.dtype)
    noise = (noise * noise_std).clamp(-noise_clip, noise_clip) * max_action
    return (next_action + noise).clamp(-max_action, max_action)


def critic_target(
    reward: torch.Tensor, next_q: torch.Tensor, gamma: float, clip_range: tuple[float, float] | None
) -> torch.Tensor:
    """y = clip(r + gamma * min_i Q'_i(s', a'), lo, hi); next_q has shape (n_critics, batch).

    Fetch episodes are truncated, never terminated, so there is no done mask.
    """
    y = reward + gamma * next_q.min(dim=0).values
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
