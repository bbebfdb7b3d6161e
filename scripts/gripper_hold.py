"""How hard a PickAndPlace policy holds the block: its gripper command (action[3]; -1 closes, +1 opens)
at every step where the block is 2 cm or more above where it started, over deterministic episodes.
Issue 31's hypothesis 1 says TD3's target smoothing on this dimension pushes a lifting TD3 policy to
hold at the bound (-1), out of the noise's reach.

    .venv/bin/python scripts/gripper_hold.py docs/results/*/FetchPickAndPlace-v4/*/s1/policy.pt --episodes 40
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from herkit.core.envs import make_env
from herkit.lab.pnp_breakdown import LIFTED  # the block counts as lifted this far above its start
from herkit.runtime.policies import load_policy


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("policies", nargs="+", help="policy.pt files or run directories")
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--seed", type=int, default=123000, help="episode i uses seed SEED + i")
    args = parser.parse_args()
    print("| policy | lifted steps | mean | median | share at -1 (<= -0.999) |\n|---|---|---|---|---|")
    for path in args.policies:
        policy = load_policy(path)
        env = make_env(policy.env_id, policy.spec.env_kwargs)
        holds = []
        for episode in range(args.episodes):
            obs, _ = env.reset(seed=args.seed + episode)
            start = obs["achieved_goal"][2]
            for _ in range(policy.spec.horizon):
                action = policy(obs)
                if obs["achieved_goal"][2] > start + LIFTED:
                    holds.append(float(action[3]))
                obs, *_ = env.step(action)
        h = np.array(holds)
        if len(h):
            print(f"| {path} | {len(h)} | {h.mean():.3f} | {np.median(h):.3f} | {(h <= -0.999).mean():.2f} |")
        else:
            print(f"| {path} | 0 | - | - | - |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
