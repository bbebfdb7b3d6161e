"""The soft actor-critic learners: SAC (Haarnoja et al. 2018) and TQC (Kuznetsov et al. 2020).

TQC is SAC with distributional critics: each of ``n_critics`` critics predicts ``n_quantiles``
quantiles of the return; the target pools every critic's quantiles at (s', a' ~ pi(s')), sorts them
and drops the ``drop_quantiles x n_critics`` largest (the truncation that controls overestimation);
the critics regress on the rest with the quantile Huber loss; the actor maximises the mean of all
quantiles. With HER, everything around the learner is herkit's: Baselines-style workers, the
normaliser, target clipping (quantile atoms are clipped like SAC's targets), demos with BC and a
Q-filter, exact resume.

Where herkit differs from SB3's SAC and sb3-contrib's TQC, on purpose:

- targets move by herkit's recipe (on the Fetch tasks Polyak 0.95 once per cycle, ``--target-update
  actor_step`` for SB3's every step with 0.995; on other goal envs every actor step at 0.95); like
  SB3, the targets are not clipped by default (the soft value adds an entropy bonus of either sign to
  the return), ``--clip-return`` clips them (TQC's atoms too);
- the recipe's sizes and rates for every learner: 3 x 256 nets, Adam at 1e-3 for the actor, the
  critics and the temperature (``actor_lr``), batch 256 per worker, 40 updates per 2 episodes per
  worker, no uniform-random warm-up (SB3's SAC: 2 x 256, 3e-4 for everything, one update per env step
  after 100 random steps; rl-zoo's Fetch TQC: 3 x 512, batch 2048, gamma 0.95, tau 0.05);
- log pi's tanh term is exact (SB3: log(1 - a^2 + 1e-6), ``squash_correction = "epsilon"``);
- SAC's critic loss is the mean over the critics: SB3's half of their sum at the default 2 critics
  (with ``--n-critics 1`` SB3's would be half of it); as in SB3, the update uses the temperature of its
  start in the target and the actor loss, and the temperature's step uses the log-probabilities of the
  actor before its step;
- the BC loss (with demos) acts on the deterministic action max_action * tanh(mean), and the Q-filter
  compares the value the actor maximises (SAC: the min of the critics; TQC: the mean of all quantiles)
  at the demo action and at that deterministic action.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import nn

from herkit.agents import losses
from herkit.agents.base import LearnerBase, TensorBatch, behaviour_cloning, frozen
from herkit.agents.networks import GaussianActor

SB3_SQUASH_EPSILON = 1e-6  # SB3's log(1 - a^2 + 1e-6) (``squash_correction = "epsilon"``)


class SoftLearner(LearnerBase):
    """SAC, or TQC with ``quantile``: a tanh-Gaussian actor, critics, their targets (no target actor) and
    the entropy temperature, and one update step."""

    quantile = False  # TQC: distributional critics, truncated pooled targets, the quantile Huber loss
    target_actor = False
    STATE = ("actor", "critic", "critic_target", "actor_opt", "critic_opt", "alpha_opt")

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        config, device = self.config, self.device
        # The temperature: learned (log alpha, as SB3) unless ent_coef fixes it.
        self.log_alpha = nn.Parameter(torch.full((), math.log(config.init_ent_coef), device=device))
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=config.actor_lr)
        if config.ent_coef is not None:
            self.log_alpha.data.fill_(math.log(config.ent_coef) if config.ent_coef > 0 else -math.inf)
        self.learn_alpha = config.ent_coef is None
        self.target_entropy = (
            float(config.target_entropy) if config.target_entropy is not None else -float(self.spec.action_dim)
        )

    def critic_outputs(self) -> int:
        return self.config.n_quantiles if self.quantile else 1

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.detach().exp()

    def networks_parameters(self) -> list[nn.Parameter]:
        """Every network's parameters and the temperature, in a fixed order (broadcast at the start of a run)."""
        return [*super().networks_parameters(), self.log_alpha]

    def _sample(self, inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(action scaled by max_action, its log density in [-1, 1]) of a ~ pi(inputs), with the learner's generator."""
        assert isinstance(self.actor, GaussianActor)  # the registry entry's actor kind
        mean, log_std = self.actor.distribution(inputs)
        noise = torch.randn(mean.shape, generator=self.generator, device=mean.device, dtype=mean.dtype)
        epsilon = SB3_SQUASH_EPSILON if self.config.squash_correction == "epsilon" else None
        action, log_prob = losses.squashed_gaussian(mean, log_std, noise, epsilon)
        return self.spec.max_action * action, log_prob

    def value(self, inputs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """What the actor maximises, shape (batch,): SAC the min of the critics, TQC the mean of all quantiles."""
        q = self.critic(inputs, action).float()
        return q.mean(dim=(0, 2)) if self.quantile else q.min(dim=0).values

    def update(self, batch: TensorBatch) -> dict[str, torch.Tensor]:
        """One critic step, an actor step every ``policy_delay`` updates, then (learned) a temperature step.

        Returns detached scalar tensors: loss/critic, q/mean, and on actor steps loss/actor, ent/alpha,
        ent/entropy (the policy's -log pi, averaged over the batch).
        """
        cfg = self.config
        alpha = self.alpha
        bonus_alpha = alpha if cfg.entropy_in_target else 0.0  # the temperature the critic's target uses
        window = batch.window
        next_inputs = batch.next_inputs if window is None else window.flat_inputs()
        with torch.no_grad(), self._autocast():
            next_action, next_log_prob = self._sample(next_inputs)
            next_q = self.critic_target(next_inputs, next_action).float()
        if self.quantile:
            next_value = losses.truncated_quantiles(next_q, cfg.drop_quantiles)
        else:
            next_value = next_q.min(dim=0).values
        if window is None:
            target = losses.soft_critic_target(
                batch.reward,
                next_value,
                next_log_prob.float(),
                bonus_alpha,
                self.gamma,
                self.clip_range,
                batch.terminal,
            )
        else:  # the soft value at the bootstrap state; the entropy of the steps between is not added
            log_prob = next_log_prob.float()
            soft = next_value - bonus_alpha * (log_prob.unsqueeze(-1) if self.quantile else log_prob)
            target = window.target(soft, self.gamma, self.clip_range)
        with self._autocast():
            q = self.critic(batch.inputs, batch.action).float()
        critic_loss = losses.quantile_huber_loss(q, target) if self.quantile else losses.critic_loss(q, target)
        self._step(self.critic_opt, critic_loss, [*self.critic.parameters()])
        metrics = {"loss/critic": critic_loss.detach(), "q/mean": q.detach()[0].mean()}
        self.updates += 1
        if self.updates % cfg.policy_delay == 0:
            with self._autocast(), frozen(self.critic):
                action, log_prob = self._sample(batch.inputs)
                q_pi = self.value(batch.inputs, action)
            log_prob = log_prob.float()
            actor_loss = (alpha * log_prob - q_pi).mean()
            if cfg.action_l2:
                actor_loss = actor_loss + cfg.action_l2 * (action.float() / self.spec.max_action).square().mean()
            if batch.is_demo is not None and self.demos is not None:
                actor_loss, demo_metrics = self._with_bc(actor_loss, batch)
                metrics.update(demo_metrics)
            self._step(self.actor_opt, actor_loss, [*self.actor.parameters()])
            if self.learn_alpha:
                self._step(self.alpha_opt, losses.temperature_loss(self.log_alpha, log_prob, self.target_entropy),
                           [self.log_alpha])  # fmt: skip
            entropy = -log_prob.detach().mean()
            metrics.update({"loss/actor": actor_loss.detach(), "ent/alpha": alpha, "ent/entropy": entropy})
            self.actor_stepped()
        return metrics

    def _with_bc(self, rl_loss: torch.Tensor, batch: TensorBatch) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """BC on the deterministic action of the demo rows; the Q-filter compares the actor's value
        (min of critics / mean of quantiles) at the demo action and at that action."""
        assert self.demos is not None and batch.is_demo is not None
        demo = batch.is_demo
        with self._autocast():
            policy_action = self.actor(batch.inputs[demo]).float()
        mask = None
        if self.demos.q_filter:
            with torch.no_grad(), self._autocast():
                q_demo = self.value(batch.inputs[demo], batch.action[demo])
                q_policy = self.value(batch.inputs[demo], policy_action)
            mask = losses.q_filter_mask(q_demo, q_policy)
        return behaviour_cloning(self.demos, self.workers, rl_loss, policy_action, batch.action[demo], mask)

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "log_alpha": self.log_alpha.detach().clone()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])


class SACLearner(SoftLearner):
    """SAC (Haarnoja et al. 2018): the min of the critics, the squared TD error."""


class TQCLearner(SoftLearner):
    """TQC (Kuznetsov et al. 2020): ``n_quantiles`` per critic, pooled, the top ``drop_quantiles`` per
    critic dropped from the target."""

    quantile = True
