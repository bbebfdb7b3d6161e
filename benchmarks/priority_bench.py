"""What energy-based prioritisation (``--prioritization energy``) costs a cycle and a batch.

    python benchmarks/priority_bench.py                         # 500k steps stored (FetchPickAndPlace's shapes)
    python benchmarks/priority_bench.py --stored 1000000 --json docs/benchmarks/priority.json

Fills a replay buffer with random Fetch-shaped episodes (T = 50, 4 workers' 8 new episodes a cycle),
then per cycle times the episodes' draw weights as the buffer keeps them (each episode's energy
computed once, when it is first drawn from) against recomputing every stored episode's energy (what
herkit did first), checking that both give the same weights; and per batch of 1,024 times the
energy-weighted draw against the uniform one. Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from herkit.core.spec import EnvSpec
from herkit.data.priority import EnergyPriority, energy_weights, trajectory_energy
from herkit.data.replay import ReplayBuffer

T = 50


def random_episodes(n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """``n`` FetchPickAndPlace-shaped episodes whose object wanders by ~1 cm a step."""
    return {
        "obs": np.zeros((n, T + 1, 25), np.float32),
        "achieved_goal": np.cumsum(rng.normal(scale=0.01, size=(n, T + 1, 3)), axis=1).astype(np.float32),
        "desired_goal": np.zeros((n, T, 3), np.float32),
        "action": np.zeros((n, T, 4), np.float32),
    }


def median_ms(times: list[float]) -> float:
    return round(statistics.median(times) * 1e3, 3)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--stored", type=int, default=500_000, help="env steps stored before timing")
    parser.add_argument("--cycles", type=int, default=20, help="cycles timed (each stores 8 new episodes)")
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--json", type=Path, help="write the results here")
    args = parser.parse_args()

    spec = EnvSpec("FetchPickAndPlace-like", obs_dim=25, goal_dim=3, action_dim=4, max_action=1.0, horizon=T)
    buffer = ReplayBuffer(spec, max(args.stored * 2, 1_000_000))
    rng = np.random.default_rng(0)
    for _ in range(args.stored // T // 1000):
        buffer.store(random_episodes(1000, rng), rng)
    priority = EnergyPriority()
    buffer.episode_weights(priority)
    kept, full, weighted, uniform = [], [], [], []
    for _ in range(args.cycles):
        buffer.store(random_episodes(8, rng), rng)
        start = time.perf_counter()
        weights = buffer.episode_weights(priority)
        kept.append(time.perf_counter() - start)
        start = time.perf_counter()
        again = energy_weights(trajectory_energy(buffer.episodes(), priority.clip, priority.dt), priority.temperature)
        full.append(time.perf_counter() - start)
        if not np.array_equal(weights, again):
            raise SystemExit("error: the kept energies' weights differ from a full recompute")
        n = len(buffer)
        start = time.perf_counter()
        rng.choice(n, size=args.batch, p=weights)
        weighted.append(time.perf_counter() - start)
        start = time.perf_counter()
        rng.integers(0, n, size=args.batch)
        uniform.append(time.perf_counter() - start)

    result = {
        "stored_steps": buffer.n_transitions_stored,
        "episodes": len(buffer),
        "cycle_weights_kept_ms": median_ms(kept),
        "cycle_weights_recomputed_ms": median_ms(full),
        "batch_draw_energy_ms": median_ms(weighted),
        "batch_draw_uniform_ms": median_ms(uniform),
        "batch": args.batch,
    }
    print(f"| {result['stored_steps']:,} steps stored ({result['episodes']:,} episodes) | median ms | ratio |")
    print("|---|---|---|")
    print(f"| a cycle's weights, energies kept per episode | {result['cycle_weights_kept_ms']} | 1 |")
    ratio = result["cycle_weights_recomputed_ms"] / max(result["cycle_weights_kept_ms"], 1e-6)
    print(f"| a cycle's weights, every energy recomputed | {result['cycle_weights_recomputed_ms']} | {ratio:.0f}x |")
    print(f"| a batch of {args.batch}: uniform draw | {result['batch_draw_uniform_ms']} | 1 |")
    ratio = result["batch_draw_energy_ms"] / max(result["batch_draw_uniform_ms"], 1e-6)
    print(f"| a batch of {args.batch}: energy-weighted draw | {result['batch_draw_energy_ms']} | {ratio:.1f}x |")
    if args.json:
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
