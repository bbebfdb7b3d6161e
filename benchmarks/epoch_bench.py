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

from herkit.core.machine import available_cores


def time_herkit(env_id: str, workers: int, cycles: int, seed: int, extra: dict[str, Any]) -> dict[str, Any]:
    from herkit.core.config import make_config
    from herkit.runtime.trainer import Trainer

    settings = {"env_id": env_id, "workers": workers, "epochs": 1, "cycles": cycles, "seed": seed}
    config = make_config({**settings, "device": "cpu", "save_buffer": False, **extra})
    with tempfile.TemporaryDirectory() as tmp:
        if config.train.processes > 1:  # several ranks: time the CLI, take rank 0's epoch from its CSV
            row, total = _time_cli(config, Path(tmp) / "run")
            threads = max(1, available_cores() // config.train.processes)
        else:
            trainer = Trainer(config, Path(tmp) / "run", echo=lambda s: None)
            threads = torch.get_num_threads()
            start = time.perf_counter()
            rows = trainer.run()
            total = time.perf_counter() - start
            row = rows[-1]
    tag = "".join(f" {k}={v}" for k, v in extra.items())
    return {
        "name": f"herkit w{workers}{tag}",
        "seconds": total,
        "env_steps": int(row["env_steps"]),
        "updates": int(row["updates"]),
        "batch": 256 * workers,
        "test_episodes": 10 * workers,
        "breakdown_s": {k[5:-2]: v for k, v in row.items() if k.startswith("time/")},
        "torch_threads": threads,
    }


def _time_cli(config: Any, run_dir: Path) -> tuple[dict[str, Any], float]:
    """One epoch of ``herkit train`` with the config's processes; (its CSV row, its epoch_s)."""
    import csv
    import subprocess

    from herkit.core.config import describe

    spec = run_dir.with_suffix(".toml")
    spec.write_text(describe(config))
    cmd = [sys.executable, "-m", "herkit", "train", "--config", str(spec), "--out", str(run_dir)]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    with open(run_dir / "progress.csv") as f:
        row = {k: float(v) if v not in ("", None) else float("nan") for k, v in list(csv.DictReader(f))[-1].items()}
    return row, row["epoch_s"]


def env_floor(env_id: str, steps: int = 2000) -> dict[str, float]:
    """The physics share of real env steps: mj_step time inside ``steps`` random-action steps.

    Timing mj_step on its own depends on the state it runs from (straight after a reset it ran ~3x
    slower here; with the arm pressed into the table, slower than whole env steps), so this times
    the env's own physics call along ordinary episodes (reset every 50 steps).
    """
    from herkit.core.envs import make_env

    env = make_env(env_id)
    raw = env.unwrapped
    physics = raw._mujoco_step  # type: ignore[attr-defined]
    spent = [0.0]

    def timed(action: Any) -> None:
        start = time.perf_counter()
        physics(action)
        spent[0] += time.perf_counter() - start

    raw._mujoco_step = timed  # type: ignore[attr-defined]
    substeps = int(getattr(raw, "n_substeps", 20))
    start = time.perf_counter()
    for i in range(steps):
        if i % 50 == 0:
            env.reset(seed=i)
        env.step(env.action_space.sample())
    total = time.perf_counter() - start
    env.close()
    return {
        "mj_step_per_s": steps * substeps / spent[0],
        "substeps": substeps,
        "env_floor_steps_per_s": steps / spent[0],
        "env_steps_per_s_one_process": steps / total,
    }


def floors(env_id: str, batches: list[int]) -> dict[str, Any]:
    """The env's physics rate, and per batch the paper learner's matmul FLOPs per update (counted on the
    update itself) over the rate of its hidden layer's matmul: the time the arithmetic alone would take."""
    from update_bench import hidden_matmul, random_batch, time_calls, update_flops

    from herkit.agents.base import make_learner
    from herkit.core.config import make_config, resolve
    from herkit.core.envs import probe

    spec, _ = probe(env_id)
    cfg = resolve(make_config({"env_id": env_id}), spec)
    cpu = torch.device("cpu")
    learner = make_learner(spec, cfg.agent, cpu, seed=0)
    out: dict[str, Any] = {"env": env_floor(env_id), "learner": {}}
    for batch in batches:
        data = random_batch(batch, cpu, obs=spec.obs_dim + spec.goal_dim, action=spec.action_dim)
        flops = update_flops(learner, data)
        entry = {"gflop_per_update": flops / 1e9}
        for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
            matmul, matmul_flops = hidden_matmul(cfg.agent.n_critics, batch, cfg.agent.hidden_size, dtype, cpu)
            time_calls(matmul, 20, cpu)
            gflops = matmul_flops / time_calls(matmul, 200, cpu) / 1e6
            entry[f"{name}_gflops"] = gflops
            entry[f"{name}_floor_ms"] = flops / (gflops * 1e9) * 1e3
        out["learner"][batch] = entry
    return out


def time_sb3(env_id: str, cycles: int, seed: int) -> dict[str, Any]:
    import gymnasium as gym
    from stable_baselines3 import TD3, HerReplayBuffer
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.noise import NormalActionNoise

    from herkit.core.envs import register_envs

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
    model.set_logger(Logger(folder=None, output_formats=[]))  # what verbose=0 logs, without SB3's /tmp/SB3-* folder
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
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra herkit setting for every herkit run, e.g. --set precision=bf16",
    )
    parser.add_argument(
        "--variants",
        nargs="+",
        default=[""],
        metavar="KEY=VALUE[,KEY=VALUE]",
        help="herkit variants to time side by side, e.g. --variants '' precision=bf16",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None, help="where to write the JSON (default benchmarks/results/)")
    args = parser.parse_args(argv)

    base = dict(kv.split("=", 1) for kv in args.set)
    variants = [dict(kv.split("=", 1) for kv in v.split(",") if kv) for v in args.variants]
    results = []
    for rep in range(args.repeats):
        for workers in args.workers:
            for variant in variants:
                if workers % int(variant.get("processes", base.get("processes", 1))):
                    continue  # workers split over processes: e.g. processes=2 times only even worker counts
                r = time_herkit(args.env, workers, args.cycles, args.seed + rep, {**base, **variant})
                print(f"[{rep + 1}/{args.repeats}] {r['name']}: {r['seconds']:.1f} s", flush=True)
                results.append(r)
        if not args.no_sb3:
            r = time_sb3(args.env, args.cycles, args.seed + rep)
            print(f"[{rep + 1}/{args.repeats}] {r['name']}: {r['seconds']:.1f} s", flush=True)
            results.append(r)
    table = summarise(results, args.cycles)
    sb3_ran = not args.no_sb3
    print(f"\n{args.env}, {args.cycles} cycles per epoch (paper 50), {available_cores()} cores")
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
    herkit_rows = [r for r in results if r["name"].startswith("herkit")]
    print("\nherkit epoch breakdown (s, first repeat):")
    keys = sorted({k for r in herkit_rows for k in r["breakdown_s"]})
    print(f"{'contender':<28}" + "".join(f"{k:>10}" for k in keys))
    seen = set()
    for r in herkit_rows:
        if r["name"] in seen:
            continue
        seen.add(r["name"])
        print(f"{r['name']:<28}" + "".join(f"{r['breakdown_s'].get(k, 0.0):10.2f}" for k in keys))
    fl = floors(args.env, sorted({256 * w for w in args.workers}))
    env = fl["env"]
    print(
        f"\nenv floor: mj_step {env['mj_step_per_s']:,.0f}/s / {env['substeps']} substeps = "
        f"{env['env_floor_steps_per_s']:,.0f} env steps/s; gymnasium-robotics step: "
        f"{env['env_steps_per_s_one_process']:,.0f}/s (one process)"
    )
    for batch, e in fl["learner"].items():
        print(
            f"learner floor, batch {batch}: {e['gflop_per_update']:.2f} GFLOP/update; matmul (B x 256 x 256) "
            f"fp32 {e['fp32_gflops']:.0f} GFLOP/s -> {e['fp32_floor_ms']:.2f} ms, "
            f"bf16 {e['bf16_gflops']:.0f} GFLOP/s -> {e['bf16_floor_ms']:.2f} ms"
        )
    for t in table:
        if not t["name"].startswith("herkit"):
            continue
        workers = t["batch"] // 256
        e = fl["learner"][t["batch"]]
        steps = 5000 * workers
        bf16 = "precision=bf16" in t["name"]
        learner_floor = 2000 * e["bf16_floor_ms" if bf16 else "fp32_floor_ms"] / 1e3
        cores = available_cores()
        env_floor_s = (steps + 500 * workers) / env["env_floor_steps_per_s"] / min(workers, cores)
        floor = learner_floor + env_floor_s
        t["floor_epoch_s"] = floor
        t["over_floor"] = t["epoch_s"] / floor
        print(
            f"{t['name']}: epoch {t['epoch_s']:.1f} s vs floor {floor:.1f} s "
            f"(learner {learner_floor:.1f} + env {env_floor_s:.1f}, serial): {t['over_floor']:.2f}x"
        )
    out = Path(args.json) if args.json else Path("benchmarks/results") / f"epoch-{time.strftime('%Y%m%d-%H%M%S')}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "env": args.env,
        "cycles": args.cycles,
        "repeats": args.repeats,
        "torch": torch.__version__,
        "cores": available_cores(),
        "machine": platform.platform(),
        "processor": platform.processor(),
        "python": sys.version.split()[0],
    }
    out.write_text(json.dumps({"meta": meta, "results": results, "table": table, "floors": fl}, indent=2))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
