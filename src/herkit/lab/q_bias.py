"""How far a run's critic is from the returns its own policy gets: Q(s, pi(s)) against the discounted
return that followed, over deterministic episodes (``scripts/q_bias.py``).

Issue 31's second hypothesis says TD3's twin minimum makes its critic pessimistic under clipped
sparse targets. A lower mean Q alone does not show that (a worse policy has a lower true value); the
bias against the returns the policy really got does. Each step's return is the discounted sum of the
episode's rewards from that step on, continued past the time limit with the last reward kept (the
critic's targets bootstrap past it: no terminal at the time limit, as in Baselines), so a policy that
holds the block at the goal at the end is worth 0 from then on and one that does not -1/(1 - gamma).
An episode the env ends (``terminated``, as PointMaze does on success) is worth nothing after its
last reward, as in training. Steps are grouped by their episode's outcome and by whether the object
is lifted 2 cm or more above where it started (PickAndPlace's hard phase). For TD3 and DDPG only: a
soft critic's Q (SAC) holds the entropy terms and values the stochastic policy, and TQC's quantiles
are truncated on purpose, so neither compares with these returns.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from herkit.core.errors import HerkitError
from herkit.lab.pnp_breakdown import LIFTED  # the object counts as lifted this far above its start


def discounted_returns(rewards: np.ndarray, gamma: float, terminated: bool = False) -> np.ndarray:
    """Each step's discounted return over one episode's rewards (T,): G_t = r_t + gamma G_{t+1}, with
    G_T = r_{T-1} / (1 - gamma) after the time limit (the last reward kept forever) and G_T = 0 after an
    episode the env ended (a terminal transition, which training does not bootstrap)."""
    rewards = np.asarray(rewards, np.float64)
    out = np.empty_like(rewards)
    g = 0.0 if terminated else rewards[-1] / (1.0 - gamma)
    for t in range(len(rewards) - 1, -1, -1):
        g = rewards[t] + gamma * g
        out[t] = g
    return out


@dataclass(frozen=True)
class Steps:
    """Every step of some deterministic episodes: the critic's inputs (normalised obs and goal), the
    action, the return that followed, the episode's outcome and whether the object was lifted at s_t."""

    inputs: np.ndarray
    actions: np.ndarray
    returns: np.ndarray
    success: np.ndarray
    lifted: np.ndarray
    outcomes: np.ndarray  # one per episode


def roll(env: Any, policy: Any, horizon: int, gamma: float, episodes: int, seed: int) -> Steps:
    """``episodes`` deterministic episodes of ``policy`` (a herkit Policy) in ``env``, reset seeds seed + i."""
    from herkit.core.spec import success_of

    inputs, actions, returns, success, lifted, outcomes = [], [], [], [], [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        start_z = float(obs["achieved_goal"][2])
        rewards, won, terminated = [], False, False
        for _ in range(horizon):
            o = np.asarray(obs["observation"], np.float32)[None]
            g = np.asarray(obs["desired_goal"], np.float32)[None]
            action = policy(obs)
            inputs.append(policy.normalizer(o, g)[0])
            actions.append(action)
            lifted.append(float(obs["achieved_goal"][2]) - start_z >= LIFTED)
            obs, reward, terminated, truncated, info = env.step(action)
            rewards.append(float(reward))
            won = success_of(info) > 0
            if terminated or truncated:
                break
        returns.append(discounted_returns(np.asarray(rewards), gamma, bool(terminated)))
        success.extend([won] * len(rewards))
        outcomes.append(won)
    return Steps(np.asarray(inputs, np.float32), np.asarray(actions, np.float32), np.concatenate(returns),
                 np.asarray(success, bool), np.asarray(lifted, bool), np.asarray(outcomes, bool))  # fmt: skip


def critic_values(critic: torch.nn.Module, inputs: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """Each critic's value of (inputs, actions), shape (n_critics, steps)."""
    with torch.no_grad():
        q = critic(torch.as_tensor(inputs), torch.as_tensor(actions)).float()
    return q.numpy().astype(np.float64)


def actor_gap(
    critic: Any, inputs: np.ndarray, actions: np.ndarray, max_action: float, action_l2: float,
    steps: int = 100, lr: float = 0.02,
) -> np.ndarray:  # fmt: skip
    """How much better than the actor's own action its critic rates the best action nearby: per step,
    the actor's objective J(a) = Q1(s, a) - action_l2 * mean((a / max_action)^2) (Baselines' actor
    loss, one row of it) at the best of ``steps`` steps of projected gradient ascent from a = pi(s),
    within the action bounds, less J(pi(s)); >= 0. An actor that has caught up with its critic has a
    gap near 0 (a local maximum); one that lags it (fewer actor steps: TD3's delay) a larger one."""
    x = torch.as_tensor(inputs)
    a = torch.as_tensor(actions).clone().requires_grad_(True)

    def objective(act: torch.Tensor) -> torch.Tensor:
        return critic.q1(x, act).float() - action_l2 * (act / max_action).square().mean(dim=-1)

    with torch.no_grad():
        start = objective(a)
    best = start.clone()
    for _ in range(steps):
        (grad,) = torch.autograd.grad(objective(a).sum(), a)
        with torch.no_grad():
            a += lr * max_action * grad.sign()
            a.clamp_(-max_action, max_action)
            best = torch.maximum(best, objective(a))
    return (best - start).numpy().astype(np.float64)


def summarise(
    q: np.ndarray, returns: np.ndarray, groups: dict[str, np.ndarray], gap: np.ndarray | None = None
) -> dict[str, Any]:
    """Per group of steps (a boolean mask each): steps, the mean return, each critic's mean Q, the
    minimum's, the bias of Q1 and of the minimum against the return, and the actor's mean gap."""
    out: dict[str, Any] = {}
    low = q.min(axis=0)
    for name, mask in groups.items():
        if not mask.any():
            out[name] = {"steps": 0}
            continue
        out[name] = {
            "steps": int(mask.sum()),
            "return": float(returns[mask].mean()),
            "q": [float(x) for x in q[:, mask].mean(axis=1)],
            "q_min": float(low[mask].mean()),
            "bias_q1": float((q[0, mask] - returns[mask]).mean()),
            "bias_min": float((low[mask] - returns[mask]).mean()),
        }
        if gap is not None:
            out[name]["actor_gap"] = float(gap[mask].mean())
    return out


def measure(run_dir: Path, episodes: int, seed: int) -> dict[str, Any]:
    """Roll ``episodes`` deterministic episodes of the run's latest checkpoint; Q against returns."""
    from herkit.agents.base import make_learner
    from herkit.agents.policy import Policy
    from herkit.core.config import from_dict
    from herkit.core.envs import make_env
    from herkit.runtime import checkpoint
    from herkit.runtime.rundir import RunDir

    state = checkpoint.load(RunDir(run_dir).latest())
    config = from_dict(state["config"])
    if config.agent.algo not in ("td3", "ddpg"):
        raise HerkitError(
            f"{run_dir} is a {config.agent.algo} run; q_bias measures deterministic actor-critics (td3, "
            "ddpg): a soft critic's Q holds entropy terms and TQC's quantiles are truncated on purpose"
        )
    policy = Policy.from_state_dict(state["policy"])
    spec = policy.spec
    learner = make_learner(spec, config.agent, torch.device("cpu"), seed=0)
    learner.load_state_dict(state["learner"])
    env = make_env(spec.env_id, spec.env_kwargs)
    try:
        steps = roll(env, policy, spec.horizon, learner.gamma, episodes, seed)
    finally:
        env.close()
    q = critic_values(learner.critic, steps.inputs, steps.actions)
    gap = actor_gap(learner.critic, steps.inputs, steps.actions, spec.max_action, float(config.agent.action_l2))
    won, up = steps.success, steps.lifted
    groups = {"all": np.ones_like(won), "successful episodes": won, "failed episodes": ~won,
              "object lifted": up, "object not lifted": ~up}  # fmt: skip
    return {
        "algo": config.agent.algo,
        "epoch": int(state["progress"]["epoch"]),
        "episodes": episodes,
        "success": float(steps.outcomes.mean()),
        "groups": summarise(q, steps.returns, groups, gap),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path, help="run directories (their checkpoints/latest.pt)")
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--seed", type=int, default=123000, help="episode i uses seed SEED + i")
    parser.add_argument("--json", type=Path, help="write the results here (a file's other runs are kept)")
    args = parser.parse_args(argv)
    results = {}
    for run in args.runs:
        try:
            results[str(run)] = measure(run, args.episodes, args.seed)
        except HerkitError as exc:  # no checkpoint (a committed run keeps its policy only), a corrupt one
            print(f"q_bias: error: {exc}", file=sys.stderr)
            return 1
    print("| run | algo, epoch | steps | success | group | steps | return | Q1 | min Q | bias Q1 | bias min Q "
          "| actor gap |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for run, r in results.items():
        for name, e in r["groups"].items():
            if not e["steps"]:
                continue
            print(f"| {run} | {r['algo']}, {r['epoch']} | {r['episodes']} ep. | {r['success']:.2f} | {name} | "
                  f"{e['steps']} | {e['return']:.2f} | {e['q'][0]:.2f} | {e['q_min']:.2f} | "
                  f"{e['bias_q1']:+.2f} | {e['bias_min']:+.2f} | {e['actor_gap']:.3f} |")  # fmt: skip
    if args.json:
        saved = json.loads(args.json.read_text()) if args.json.exists() else {}
        args.json.write_text(json.dumps({**saved, **results}, indent=1) + "\n")
    return 0
