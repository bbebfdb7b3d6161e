"""How fast a rollout's envs step: in the learner's process against split over env processes.

    python benchmarks/rollout_bench.py           # FetchPickAndPlace-v4: 4, 8, 16 envs x 0 / 2 / 4 processes
    python benchmarks/rollout_bench.py --env FetchPush-v4 --envs 8 --processes 0 2 --json docs/benchmarks/rollout.json

For each count in ``--envs`` (8 is a 4-worker run's rollout: 4 workers x 2 episodes a cycle), steps
that many envs through whole episodes of seeded random actions, as ``run_episodes`` does in training,
with the envs in this process (``--rollout-processes 0``) or split over N worker processes, the
contenders alternating (the machine is noisy). Every contender must return the same episodes, bit for
bit (the rollouts are the same data either way). The table gives env steps a second, the seconds
20,000 steps (one epoch of 4 workers) take, each contender's time against the first (the envs in
this process), and what a step costs when no env steps (all inactive): the pipe round trip with a
step's data. The parent's policy call is a random draw here, so a real policy adds the same time to
every contender. Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np

from herkit.core.envs import probe
from herkit.core.spec import EnvSpec
from herkit.runtime.rollout import EnvPool, run_episodes


def episodes_digest(episodes: dict[str, np.ndarray]) -> str:
    digest = hashlib.sha256()
    for key in sorted(episodes):
        digest.update(np.ascontiguousarray(episodes[key]).tobytes())
    return digest.hexdigest()[:16]


def time_rounds(pool: EnvPool, spec: EnvSpec, rounds: int, seed: int) -> tuple[float, int, str]:
    """Seconds for ``rounds`` batches of episodes, env steps taken, and the episodes' digest."""
    rng = np.random.default_rng(seed)

    def act(obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, size=(obs.shape[0], spec.action_dim)).astype(np.float32)

    digest, steps = hashlib.sha256(), 0
    start = time.perf_counter()
    for r in range(rounds):
        seeds = np.arange(pool.n_envs) + seed * 1000 + r * pool.n_envs
        batch = run_episodes(pool, spec, act, seeds)
        steps += int(batch.episodes["lengths"].sum())
        digest.update(episodes_digest({**batch.episodes, "success": batch.success, "returns": batch.returns}).encode())
    return time.perf_counter() - start, steps, digest.hexdigest()[:16]


def idle_step_us(pool: EnvPool, action_dim: int, n: int = 300) -> float:
    """Microseconds a step takes when no env steps (every env inactive): in the learner's process the
    stacking of the last results, across processes that plus the pipe round trip with a step's data."""
    pool.reset(np.arange(pool.n_envs))
    actions = np.zeros((pool.n_envs, action_dim), np.float32)
    pool.step(actions)  # every env's last step, which the inactive steps repeat
    idle = np.zeros(pool.n_envs, bool)
    start = time.perf_counter()
    for _ in range(n):
        pool.step(actions, idle)
    return (time.perf_counter() - start) / n * 1e6


def time_envs(env_id: str, n_envs: int, processes: list[int], steps: int, repeats: int) -> list[dict[str, Any]]:
    """One table's rows: ``n_envs`` envs under each process count, ~``steps`` env steps a timing."""
    rounds = max(1, steps // (n_envs * 50))
    pools = {p: EnvPool(env_id, n_envs, processes=p) for p in processes}
    times: dict[int, list[float]] = {p: [] for p in processes}
    idle: dict[int, list[float]] = {p: [] for p in processes}
    spec, _ = probe(env_id)
    steps_done: dict[int, int] = {}
    try:
        for _ in range(2):  # warm-up: imports, first resets
            for pool in pools.values():
                time_rounds(pool, spec, 1, seed=0)
        for repeat in range(repeats):
            digests = {}
            for p, pool in pools.items():
                seconds, steps_done[p], digests[p] = time_rounds(pool, spec, rounds, seed=repeat + 1)
                times[p].append(seconds)
                idle[p].append(idle_step_us(pool, spec.action_dim))
            if len(set(digests.values())) != 1:
                raise SystemExit(f"error: the contenders returned different episodes: {digests}")
    finally:
        for pool in pools.values():
            pool.close()
    base = statistics.median(times[processes[0]])
    rows = []
    for p in processes:
        median = statistics.median(times[p])
        rate = steps_done[p] / median
        rows.append(
            {
                "envs": n_envs,
                "processes": p,
                "seconds": [round(s, 3) for s in times[p]],
                "median_s": round(median, 3),
                "env_steps": steps_done[p],
                "steps_per_s": round(rate, 1),
                "s_per_20k_steps": round(20_000 / rate, 2),
                "time_vs_first": round(median / base, 3),
                "idle_step_us": round(statistics.median(idle[p]), 1),
            }
        )
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="FetchPickAndPlace-v4")
    parser.add_argument(
        "--envs",
        type=int,
        nargs="+",
        default=[4, 8, 16],
        help="envs stepped in lock-step, one table each (4 workers x 2 rollouts, the preset's and the paper's: 8)",
    )
    parser.add_argument("--processes", type=int, nargs="+", default=[0, 2, 4], help="0 = this process")
    parser.add_argument("--steps", type=int, default=4000, help="env steps a timing (whole rounds of episodes)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path, help="write the results here")
    args = parser.parse_args()

    rows = [row for n in args.envs for row in time_envs(args.env, n, args.processes, args.steps, args.repeats)]
    print(
        f"{args.env}, ~{args.steps} env steps a timing, {args.repeats} repeats, {os.cpu_count()} CPUs; "
        "the same episodes in every contender"
    )
    head = f"| envs | rollout processes | env steps/s | s per 20,000 steps | time / processes {args.processes[0]} |"
    print(f"{head} a step with no env stepped (us) |")
    print("|---|---|---|---|---|---|")
    for row in rows:
        name = "0 (this process)" if row["processes"] == 0 else str(row["processes"])
        line = f"| {row['envs']} | {name} | {row['steps_per_s']:,.0f} | {row['s_per_20k_steps']} |"
        print(f"{line} {row['time_vs_first']:.2f} | {row['idle_step_us']:.0f} |")
    result = {
        "env": args.env,
        "steps_per_timing": args.steps,
        "repeats": args.repeats,
        "cpus": os.cpu_count(),
        "same_episodes": True,
        "rows": rows,
    }
    out = args.json or Path(__file__).parent / "results" / "rollout.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
