"""The one Policy object: actor + normaliser stats, used by training rollouts,
evaluation, demo recording, rendering and :func:`herkit.load_policy` (which reads one from a file:
:mod:`herkit.runtime.policies`)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from herkit.agents.exploration import Rng
from herkit.agents.networks import ACTORS, Actor
from herkit.agents.normalizer import InputNormalizer
from herkit.core.spec import EnvSpec

SINGLE_THREAD_BATCH = 64  # batches up to this size act on one torch thread


def _numpy(out: Any) -> Any:
    """Actions as float32 numpy (a tuple of tensors, as a Gaussian actor's distribution, stays tensors)."""
    return out if isinstance(out, tuple) else out.float().cpu().numpy()


class Policy:
    """Deterministic goal-conditioned policy ``pi(observation, desired_goal)``.

    ``policy(obs)`` takes one observation dict as Gymnasium returns it, or a dict
    of batched arrays, and returns the action(s) as a float32 numpy array.
    """

    def __init__(self, actor: Actor, normalizer: InputNormalizer, spec: EnvSpec, device: torch.device) -> None:
        self.actor, self.normalizer, self.spec, self.device = actor, normalizer, spec, device

    @property
    def env_id(self) -> str:
        return self.spec.env_id

    @torch.no_grad()
    def act(self, obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Batched deterministic actions for raw (obs, goal) arrays of shape (batch, dim)."""
        return self._run(self.actor, obs, goal)

    @torch.no_grad()
    def sample(self, obs: np.ndarray, goal: np.ndarray, rng: Rng) -> np.ndarray:
        """Batched actions sampled from a stochastic (tanh-Gaussian) policy, the noise drawn from ``rng``."""
        actor = self.actor
        if not actor.stochastic:
            raise TypeError("sample() needs a stochastic policy (tanh-Gaussian); deterministic ones explore with noise")
        distribution = actor.distribution  # type: ignore[attr-defined]  # every stochastic actor has one
        mean, log_std = (x.cpu().numpy().astype(np.float64) for x in self._run(distribution, obs, goal))
        u = mean + np.exp(log_std) * rng.standard_normal(mean.shape)
        return (actor.max_action * np.tanh(u)).astype(np.float32)

    def _run(self, fn: Any, obs: np.ndarray, goal: np.ndarray) -> Any:
        inputs = torch.from_numpy(self.normalizer(obs, goal)).to(self.device)
        if self.device.type != "cpu" or inputs.shape[0] > SINGLE_THREAD_BATCH:
            return _numpy(fn(inputs))
        # A few rows: splitting them over torch's threads costs more than it saves (1 ms per call
        # with 4 envs on 2 busy cores, 8 ms when another process holds a core; 0.07 ms on one
        # thread). The result is bitwise the same: no reduction is split across threads.
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            return _numpy(fn(inputs))
        finally:
            torch.set_num_threads(threads)

    def __call__(self, observation: Mapping[str, Any]) -> np.ndarray:
        obs = np.asarray(observation["observation"], np.float32)
        goal = np.asarray(observation["desired_goal"], np.float32)
        if obs.shape[-1] != self.spec.obs_dim or goal.shape[-1] != self.spec.goal_dim:
            raise ValueError(
                f"policy for {self.env_id} expects observation dim {self.spec.obs_dim} and goal dim "
                f"{self.spec.goal_dim}, got {obs.shape} and {goal.shape}"
            )
        single = obs.ndim == 1
        action = self.act(obs.reshape(-1, self.spec.obs_dim), goal.reshape(-1, self.spec.goal_dim))
        return action[0] if single else action

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to rebuild the policy, weights_only-loadable."""
        return {
            "spec": dataclasses.asdict(self.spec),
            "hidden_size": self.actor.net[0].out_features,
            "hidden_layers": (len(self.actor.net) - 1) // 2,
            "actor_kind": self.actor.kind,
            "clip_obs": self.normalizer.clip_obs,
            "norm_eps": self.normalizer.obs.eps,
            "clip_norm": self.normalizer.obs.clip,
            "actor": {k: v.detach().cpu() for k, v in self.actor.state_dict().items()},
            "normalizer": self.normalizer.state_dict(),
        }

    @classmethod
    def from_state_dict(cls, state: Mapping[str, Any], device: torch.device | str = "cpu") -> Policy:
        spec = EnvSpec(**state["spec"])
        device = torch.device(device)
        kind = ACTORS[state.get("actor_kind", Actor.kind)]
        actor = kind(
            spec.obs_dim + spec.goal_dim,
            spec.action_dim,
            int(state["hidden_size"]),
            int(state["hidden_layers"]),
            spec.max_action,
        )
        actor.load_state_dict(state["actor"])
        actor.to(device).eval()
        normalizer = InputNormalizer(
            spec.obs_dim, spec.goal_dim, float(state["clip_obs"]), float(state["norm_eps"]), float(state["clip_norm"])
        )
        normalizer.load_state_dict(state["normalizer"])
        return cls(actor, normalizer, spec, device)
