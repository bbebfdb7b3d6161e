"""Record FetchPickAndPlace demos from a hand-written controller that grasps and lifts, as a Minari
demo set for ``herkit train --demos``: the control for the question whether the paper's students
stall because of what their teachers' demos show (a teacher that only pushes records no lift).

    .venv/bin/python scripts/scripted_pnp_demos.py --episodes 100 -o runs/demos/pnp-scripted-100

The controller looks only at the observation (gripper position, the object relative to it, the
finger opening), so it acts on a batch of envs at once: move above the object with the fingers
open, go down around it, close, then carry it to the target. Only successful episodes are kept
(``herkit.lab.recording.record_from_policy``, as ``herkit demos record`` does for a trained policy).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ENV_ID = "FetchPickAndPlace-v4"
GAIN = 10.0  # action per metre of error (the env moves the gripper 5 cm per unit of action)
ABOVE = 0.04  # approach height above the object
ALIGNED = 0.008  # xy error under which the gripper goes down
AROUND = 0.012  # distance from the object's centre at which the fingers close
HELD = 0.06  # finger opening under which a closed grip holds the object (5 cm box, 10 cm open)


def scripted_actions(obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Actions (batch, 4) for Fetch observations (batch, 25) and targets (batch, 3)."""
    grip, obj, rel = obs[:, 0:3], obs[:, 3:6], obs[:, 6:9]
    opening = obs[:, 9] + obs[:, 10]
    around = np.linalg.norm(rel, axis=1) < AROUND
    held = around & (opening < HELD)
    aligned = np.linalg.norm(rel[:, :2], axis=1) < ALIGNED

    target = np.where(aligned[:, None], obj, obj + [0.0, 0.0, ABOVE])  # first above it, then down to it
    target = np.where(held[:, None], goal - rel, target)  # holding it: bring the object to the goal
    target = np.where((around & ~held)[:, None], grip, target)  # closing: stay put
    move = np.clip(GAIN * (target - grip), -1.0, 1.0)
    fingers = np.where(around, -1.0, 1.0)  # close around the object, else open
    return np.concatenate([move, fingers[:, None]], axis=1).astype(np.float32)


class ScriptedPolicy:
    """What ``record_from_policy`` needs of a policy: its env and ``act(obs, goal)``."""

    def __init__(self) -> None:
        from herkit.core.envs import probe

        self.spec, _ = probe(ENV_ID, {})
        self.env_id = ENV_ID

    def act(self, obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        return scripted_actions(np.asarray(obs, np.float64), np.asarray(goal, np.float64))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=100, help="successful episodes to keep")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("-o", "--out", type=Path, required=True, help="where to write the Minari dataset")
    args = parser.parse_args()

    from dataclasses import replace

    from herkit.data import demos
    from herkit.lab.recording import record_from_policy

    policy = ScriptedPolicy()
    recorded, attempts = record_from_policy(policy, args.episodes, seed=args.seed)  # type: ignore[arg-type]
    meta = {"source": "scripts/scripted_pnp_demos.py", "algo": "scripted", "seed": args.seed, "attempts": attempts}
    recorded = replace(recorded, metadata=meta)
    demos.save(recorded, args.out, policy.spec)
    print(f"{args.out}: {recorded.summary()} | kept {recorded.n_episodes} of {attempts} attempts")
    return 0


if __name__ == "__main__":
    sys.exit(main())
