"""Time one paper-recipe epoch: herkit vs Stable-Baselines3 TD3 + HerReplayBuffer.

An epoch of the paper's recipe per worker: 50 cycles x (2 episodes of 50 steps,
40 updates at batch 256), then 10 deterministic test episodes; herkit with
``--workers N`` does N times the episodes and batch N x 256. The contenders
alternate within one run (the machine is noisy), and the table shows ratios.

    python benchmarks/epoch_bench.py                    # FetchPush-v4, herkit w1 and SB3, 1 repeat
    python benchmarks/epoch_bench.py --workers 1 4 --repeats 2 --json out.json
    python benchmarks/epoch_bench.py --cycles 10        # a fifth of an epoch, for a quick look

SB3 is configured as close to the recipe as it allows: 3x256 nets, lr 1e-3,
batch 256, buffer 1e6, gamma 0.98, tau 0.05, 'future' HER with k = 4, Gaussian
noise 0.2, train_freq 2 episodes with 40 gradient steps, TD3 delay / smoothing.
It has no random-action exploration, action L2 penalty, target clipping or
input normaliser; those cost herkit time, not SB3.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch


def time_herkit(env_id: str, workers: int, cycles: int, seed: int) -> dict[str, Any]:
    from herkit.config import make_config
    from herkit.train import Trainer

    config = make_config(
        {
            "env_id": env_id,
            "workers": workers,
            "epochs": 1,
            "cycles": cycles,
            "seed": seed,
            "device": "cpu",
            "save_buffer": False,
        }
    )
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(config, Path(tmp) / "run", echo=lambda s: None)
        start = time.perf_counter()
        rows = trainer.run()
        total = time.perf_counter() - start
    row = rows[-1]
    return {
        "name": f"herkit w{workers}",
        "seconds": total,
        "env_steps": int(row["env_steps"]),
        "updates": int(row["updates"]),
        "batch": 256 * workers,
        "test_episodes": 10 * workers,
    }


def time_sb3(env_id: str, cycles: int, seed: int) -> dict[str, Any]:
    import gymnasium as gym
    from stable_baselines3 import TD3, HerReplayBuffer
    from stable_baselines3.common.noise import NormalActionNoise

    from herkit.envs import register_envs

    register_envs()
    env = gym.make(env_id)
    horizon = env.spec.max_episode_steps  # type: ignore[union-attr]
    n_actions = env.action_space.shape[0]  # type: ignore[index]
    model = TD3(
        "MultiInputPolicy",
        env,
        learning_rate=1e-3,
        buffer_size=1_000_000,
        batch_size=256,
        gamma=0.98,
        tau=0.05,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={"n_sampled_goal": 4, "goal_selection_strategy": "future"},
        policy_kwargs={"net_arch": [256, 256, 256]},
        action_noise=NormalActionNoise(np.zeros(n_actions), 0.2 * np.ones(n_actions)),
        train_freq=(2, "episode"),
        gradient_steps=40,
        learning_starts=2 * horizon,
        policy_delay=2,
        target_policy_noise=0.2,
        target_noise_clip=0.5,
        seed=seed,
        verbose=0,
        device="cpu",
    )
    steps = cycles * 2 * horizon
    start = time.perf_counter()
    model.learn(total_timesteps=steps)
    test_env = gym.make(env_id)
    for episode in range(10):
        obs, _ = test_env.reset(seed=seed + episode)
        for _ in range(horizon):
            action, _ = model.predict(obs, deterministic=True)
            obs, *_ = test_env.step(action)
    total = time.perf_counter() - start
    # SB3 skips training until learning_starts: its first cycle has no updates.
    updates = (cycles - 1) * 40
    return {
        "name": "sb3 td3+her",
        "seconds": total,
        "env_steps": steps,
        "updates": updates,
        "batch": 256,
        "test_episodes": 10,
    }


def summarise(results: list[dict[str, Any]], cycles: int) -> list[dict[str, Any]]:
    names = list(dict.fromkeys(r["name"] for r in results))
    table = []
    for name in names:
        runs = [r for r in results if r["name"] == name]
        seconds = statistics.median(r["seconds"] for r in runs)
        first = runs[0]
        table.append(
            {
                "name": name,
                "repeats": len(runs),
                "seconds": seconds,
                "seconds_all": [r["seconds"] for r in runs],
                "epoch_s": seconds * 50 / cycles,
                "env_steps_per_s": first["env_steps"] / seconds,
                "updates_per_s": first["updates"] / seconds,
                "batch": first["batch"],
                "samples_per_s": first["updates"] * first["batch"] / seconds,
            }
        )
    sb3 = next((t for t in table if t["name"].startswith("sb3")), None)
    for t in table:
        # Plain ratio of epoch times; a wN epoch does N times the episodes and N x the batch.
        t["sb3_time_over_herkit"] = sb3["seconds"] / t["seconds"] if sb3 else None
        t["sample_throughput_vs_sb3"] = t["samples_per_s"] / sb3["samples_per_s"] if sb3 else None
    return table


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="FetchPush-v4")
    parser.add_argument("--workers", type=int, nargs="+", default=[1], help="herkit worker counts to time")
    parser.add_argument("--cycles", type=int, default=50, help="cycles per timed epoch (paper: 50)")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--no-sb3", action="store_true", help="time herkit only")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None, help="where to write the JSON (default benchmarks/results/)")
    args = parser.parse_args(argv)

    results = []
    for rep in range(args.repeats):
        for workers in args.workers:
            r = time_herkit(args.env, workers, args.cycles, args.seed + rep)
            print(f"[{rep + 1}/{args.repeats}] {r['name']}: {r['seconds']:.1f} s", flush=True)
            results.append(r)
        if not args.no_sb3:
            r = time_sb3(args.env, args.cycles, args.seed + rep)
            print(f"[{rep + 1}/{args.repeats}] {r['name']}: {r['seconds']:.1f} s", flush=True)
            results.append(r)
    table = summarise(results, args.cycles)
    sb3_ran = not args.no_sb3
    print(f"\n{args.env}, {args.cycles} cycles per epoch (paper 50), torch threads {torch.get_num_threads()}")
    print(
        f"{'contender':<14} {'s/epoch':>8} {'env steps/s':>12} {'updates/s':>10} {'batch':>6} "
        f"{'samples/s':>10} {'SB3 s / s':>9} {'samples/s vs SB3':>16}"
    )
    for t in table:
        ratio = f"{t['sb3_time_over_herkit']:.2f}x" if sb3_ran else "-"
        throughput = f"{t['sample_throughput_vs_sb3']:.2f}x" if sb3_ran else "-"
        print(
            f"{t['name']:<14} {t['epoch_s']:8.1f} {t['env_steps_per_s']:12.0f} {t['updates_per_s']:10.1f} "
            f"{t['batch']:6d} {t['samples_per_s']:10.0f} {ratio:>9} {throughput:>16}"
        )
    print(
        "SB3 s / s: SB3's epoch time over this one's (a wN epoch does N x the episodes at N x the batch); "
        "samples/s: gradient samples (updates x batch) per second."
    )
    out = Path(args.json) if args.json else Path("benchmarks/results") / f"epoch-{time.strftime('%Y%m%d-%H%M%S')}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "env": args.env,
        "cycles": args.cycles,
        "repeats": args.repeats,
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "machine": platform.platform(),
        "processor": platform.processor(),
        "python": sys.version.split()[0],
    }
    out.write_text(json.dumps({"meta": meta, "results": results, "table": table}, indent=2))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
