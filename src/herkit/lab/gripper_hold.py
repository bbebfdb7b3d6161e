"""How hard a PickAndPlace policy holds the block: its gripper command (action[3]; -1 closes, +1 opens)
at every step where the block is 2 cm or more above where it started, over deterministic episodes.
Issue 31's hypothesis 1 says TD3's target smoothing on this dimension pushes a lifting TD3 policy to
hold at the bound (-1), out of the noise's reach.

    .venv/bin/python scripts/gripper_hold.py docs/results/*/FetchPickAndPlace-v4/*/s1/policy.pt --episodes 40 \\
        --json docs/results/td3-pnp/gripper_hold.json

Episode i resets with seed ``--seed + i`` and runs the policy's horizon (an episode the env ends stops
there). ``--json`` adds each policy's numbers to the file, keeping its other policies.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from herkit.core.envs import make_env
from herkit.lab.pnp_breakdown import LIFTED  # the block counts as lifted this far above its start
from herkit.runtime.policies import load_policy

AT_BOUND = -0.999  # a command at or below this holds at the bound


def hold_commands(env: Any, policy: Any, horizon: int, episodes: int, seed: int) -> np.ndarray:
    """The gripper command (action[3]) at each step whose observation has the object LIFTED above its
    height at reset, over ``episodes`` deterministic episodes."""
    holds = []
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        start = obs["achieved_goal"][2]
        for _ in range(horizon):
            action = policy(obs)
            if obs["achieved_goal"][2] > start + LIFTED:
                holds.append(float(action[3]))
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break
    return np.asarray(holds, np.float64)


def summarise(holds: np.ndarray, episodes: int, seed: int) -> dict[str, Any]:
    """The JSON entry of one policy: lifted steps, mean and median command, the share at the bound."""
    out: dict[str, Any] = {"episodes": episodes, "seed": seed, "lifted_steps": int(len(holds))}
    if len(holds):
        out |= {"mean": float(holds.mean()), "median": float(np.median(holds))}
        out["share_at_bound"] = float((holds <= AT_BOUND).mean())
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("policies", nargs="+", help="policy.pt files or run directories")
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--seed", type=int, default=123000, help="episode i uses seed SEED + i")
    parser.add_argument("--json", type=Path, help="add the results to this file (its other policies are kept)")
    args = parser.parse_args(argv)
    print("| policy | lifted steps | mean | median | share at -1 (<= -0.999) |\n|---|---|---|---|---|")
    results = {}
    for path in args.policies:
        policy = load_policy(path)
        env = make_env(policy.env_id, policy.spec.env_kwargs)
        entry = summarise(
            hold_commands(env, policy, policy.spec.horizon, args.episodes, args.seed), args.episodes, args.seed
        )
        results[str(path)] = entry
        if entry["lifted_steps"]:
            print(f"| {path} | {entry['lifted_steps']} | {entry['mean']:.3f} | {entry['median']:.3f} | "
                  f"{entry['share_at_bound']:.2f} |")  # fmt: skip
        else:
            print(f"| {path} | 0 | - | - | - |")
    if args.json:
        saved = json.loads(args.json.read_text()) if args.json.exists() else {}
        args.json.write_text(json.dumps({**saved, **results}, indent=1, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
