"""The generality benchmark: goal envs that are not the Fetch tasks, herkit against SB3 at one env-step budget.

Each (env, learner, seed) of a spec runs in its own process, one at a time, with one torch thread, and
writes a curve: test success against env steps and wall time. Finished runs are skipped, so running the
spec again after a stop goes on where it ended. Then a table (env steps and wall time to 0.5 / 0.9, the final
success and the mean of the last 3 test points, per run and as the median over seeds), JSON and a figure.

    python benchmarks/generality.py experiments/generality.toml -o docs/results/generality
    python benchmarks/generality.py SPEC -o DIR --envs PointMass --learners herkit sb3-td3 --seeds 1
    python benchmarks/generality.py SPEC -o DIR --no-train          # table and figure of what is there

The figure has a panel an env, test success against env steps (each seed thin, the median over seeds
bold) above the same against wall time. Its lines are the spec's ``[figure] lines`` where it has them,
each a label and a learner, with ``envs`` naming the envs where another learner is that line (herkit's
defaults differ by env): ``{label = "herkit", learner = "herkit-a", envs = {Maze = "herkit-b"}}``;
else one line a learner.

Both are tested alike: every ``eval_every`` env steps (a spec's env may set its own) on
``test_episodes`` deterministic episodes; for herkit that is an epoch of that many env steps (its
``cycles``, which set only when tests happen) and ``test_episodes / workers`` test episodes per worker.

Learners (a spec's ``kind``): ``herkit`` (``herkit.train`` with the spec's settings over herkit's
defaults, test success the epoch's), ``sb3-td3`` (Stable
Baselines3 TD3 + HerReplayBuffer) and ``sb3-tqc`` (sb3-contrib TQC + HerReplayBuffer). SB3 runs as a
user of Baselines' recipe would set it up: 'future' relabelling with k = 4, 40 gradient steps after
every 2 episodes, batch 256, three layers of 256, learning rate 1e-3, tau 0.05, Gaussian action noise
0.2 (TD3), observations normalised (VecNormalize), and herkit's discount 1 - 1/T so that both learn
the same return. SB3's wall time leaves its testing out (herkit's includes its own).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

from herkit.lab.solve import median_or_never

THRESHOLDS = (0.5, 0.9)
KINDS = ("herkit", "sb3-td3", "sb3-tqc")
# Set by the benchmark for every learner: one thread, the seed, the budget, and for herkit an epoch of
# eval_every env steps tested on test_episodes episodes, so that herkit and SB3 are tested alike.
RESERVED = {"threads", "seed", "epochs", "cycles", "test_rollouts", "run_dir", "out", "total_timesteps"}


class SpecError(ValueError):
    """A benchmark spec that cannot be run (one line: the file and what is wrong)."""


CURVE_COLUMNS = ("env_steps", "wall_s", "success")


# ----------------------------------------------------------------------------------------------- spec
def load_spec(path: Path) -> dict[str, Any]:
    """Read and check a benchmark spec (``[benchmark]``, ``[envs.NAME]``, ``[learners.NAME]``)."""
    try:
        spec = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise SpecError(f"cannot read {path}: {exc}") from None
    bench = spec.get("benchmark", {})
    envs, learners = spec.get("envs", {}), spec.get("learners", {})
    if not envs or not learners:
        raise SpecError(f"{path}: needs [envs.NAME] and [learners.NAME] tables")
    for name, env in envs.items():
        if "id" not in env or "steps" not in env:
            raise SpecError(f"{path}: envs.{name} needs id and steps")
    for name, learner in learners.items():
        reserved = set(learner) & RESERVED
        if reserved:
            raise SpecError(f"{path}: learners.{name} sets {', '.join(sorted(reserved))}, which the benchmark sets")
        if learner.get("kind") not in KINDS:
            raise SpecError(f"{path}: learners.{name}.kind must be {', '.join(KINDS)}; got {learner.get('kind')!r}")
    lines = figure_lines(spec.get("figure", {}), envs, learners, path)
    return {
        "seeds": list(bench.get("seeds", [1, 2, 3])),
        "eval_every": int(bench.get("eval_every", 5000)),
        "test_episodes": int(bench.get("test_episodes", 20)),
        "envs": envs,
        "learners": learners,
        "figure": lines,
    }


def figure_lines(
    figure: dict[str, Any], envs: dict[str, Any], learners: dict[str, Any], path: Path
) -> list[dict[str, Any]]:
    """The figure's lines: ``[figure] lines`` checked against the spec, else one line a learner."""
    if "lines" not in figure:
        return [{"label": name, "learner": name, "envs": {}} for name in learners]
    out = []
    for index, line in enumerate(figure["lines"]):
        where = f"{path}: figure.lines[{index}]"
        if not isinstance(line, dict) or not isinstance(line.get("label"), str) or "learner" not in line:
            raise SpecError(f"{where} needs a label and a learner")
        named = {None: line["learner"], **line.get("envs", {})}
        unknown_envs = sorted(set(named) - {None} - set(envs))
        unknown = sorted(set(named.values()) - set(learners))
        if unknown_envs or unknown:
            raise SpecError(f"{where} names what the spec has not: {', '.join(unknown_envs + unknown)}")
        out.append({"label": line["label"], "learner": line["learner"], "envs": dict(line.get("envs", {}))})
    return out


def run_dir(out: Path, env: str, learner: str, seed: int) -> Path:
    return out / "runs" / env / learner / f"s{seed}"


def eval_every(env: dict[str, Any], spec: dict[str, Any]) -> int:
    """Env steps between test points: the env's own ``eval_every``, else the benchmark's."""
    return int(env.get("eval_every", spec["eval_every"]))


# ------------------------------------------------------------------------------------------- one run
def herkit_schedule(env: dict[str, Any], settings: dict[str, Any], spec: dict[str, Any]) -> dict[str, Any]:
    """herkit's cycles per epoch and test episodes per worker that test it as SB3 is tested: an epoch of
    ``eval_every`` env steps (cycles only set when tests happen; the targets' cycle schedule counts
    cycles, not epochs) and ``test_episodes`` test episodes."""
    from herkit.core.config import make_config, resolve
    from herkit.core.envs import probe, register_envs

    register_envs()
    env_spec = probe(env["id"], env.get("kwargs"))[0]
    horizon = env_spec.horizon
    overrides = {k: v for k, v in settings.items() if k != "kind"}
    config = resolve(make_config({**overrides, "env_id": env["id"]}), env_spec)
    per_cycle = config.train.workers * config.train.rollouts_per_worker * horizon
    every = eval_every(env, spec)
    if every % per_cycle or spec["test_episodes"] % config.train.workers:
        raise SpecError(
            f"eval_every {every} must be a multiple of a cycle's {per_cycle} env steps and test_episodes "
            f"{spec['test_episodes']} of the {config.train.workers} workers"
        )
    return {"cycles": every // per_cycle, "test_rollouts": spec["test_episodes"] // config.train.workers}


def run_herkit(
    env: dict[str, Any], settings: dict[str, Any], seed: int, where: Path, spec: dict[str, Any]
) -> list[dict[str, float]]:
    import shutil

    import herkit

    budget = int(env["steps"])
    schedule = herkit_schedule(env, settings, spec)
    work = where / "run"
    shutil.rmtree(work, ignore_errors=True)

    def enough(row: dict[str, Any], policy: Any) -> bool:
        return float(row["env_steps"]) < budget

    run = herkit.train(
        env["id"],
        out=work,
        seed=seed,
        epochs=10_000,  # the callback stops the run at the budget
        threads=1,
        verbose=False,
        callback=enough,
        **({"env_kwargs": env["kwargs"]} if env.get("kwargs") else {}),
        **schedule,
        **settings,
    )
    for name in ("config.json", "progress.csv"):
        shutil.copy(work / name, where / name)
    from herkit.runtime.policies import export_policy

    export_policy(work, "latest", where / "policy.pt")
    shutil.rmtree(work)
    return [
        {"env_steps": float(r["env_steps"]), "wall_s": float(r["wall_s"]), "success": float(r["test/success_rate"])}
        for r in run.rows
        if float(r["env_steps"]) <= budget or r is run.rows[0]
    ]


def run_sb3(kind: str, env: dict[str, Any], settings: dict[str, Any], seed: int, spec: dict[str, Any]) -> list[dict]:
    import numpy as np
    import torch
    from stable_baselines3 import TD3, HerReplayBuffer
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from herkit.core.envs import make_env, register_envs
    from herkit.core.spec import success_of

    torch.set_num_threads(1)
    register_envs()
    env_id, kwargs = env["id"], env.get("kwargs")
    venv = VecNormalize(DummyVecEnv([lambda: make_env(env_id, kwargs)]), norm_obs=True, norm_reward=False)
    horizon = venv.envs[0].spec.max_episode_steps
    n_actions = int(np.prod(venv.action_space.shape or (1,)))
    common = dict(
        learning_rate=1e-3,
        buffer_size=1_000_000,
        batch_size=256,
        gamma=1.0 - 1.0 / horizon,
        tau=0.05,
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={"n_sampled_goal": 4, "goal_selection_strategy": "future"},
        policy_kwargs={"net_arch": [256, 256, 256]},
        train_freq=(2, "episode"),
        gradient_steps=40,
        learning_starts=2 * horizon,
        seed=seed,
        verbose=0,
        device="cpu",
    )
    common.update(settings)
    model: Any
    if kind == "sb3-td3":
        noise = NormalActionNoise(np.zeros(n_actions), 0.2 * np.ones(n_actions))
        model = TD3("MultiInputPolicy", venv, action_noise=noise, **common)
    else:
        from sb3_contrib import TQC

        model = TQC("MultiInputPolicy", venv, **common)
    model.set_logger(Logger(folder=None, output_formats=[]))  # what verbose=0 logs, without SB3's /tmp/SB3-* folder
    test_env = make_env(env_id, kwargs)
    every = eval_every(env, spec)
    curve: list[dict[str, float]] = []
    clock = {"start": time.perf_counter(), "testing": 0.0}

    def test() -> float:
        started = time.perf_counter()
        successes = []
        for episode in range(spec["test_episodes"]):
            obs, _ = test_env.reset(seed=10_000 * seed + len(curve) * 1000 + episode)
            info: dict[str, Any] = {}
            for _ in range(horizon):
                action, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
                obs, _, terminated, truncated, info = test_env.step(action)
                if terminated or truncated:
                    break
            successes.append(success_of(info))
        clock["testing"] += time.perf_counter() - started
        return float(np.mean(successes))

    class Every(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % every == 0:
                success = test()
                wall = time.perf_counter() - clock["start"] - clock["testing"]
                curve.append({"env_steps": float(self.num_timesteps), "wall_s": round(wall, 3), "success": success})
                steps = self.num_timesteps
                print(f"{kind} {env_id} s{seed}: {steps} steps {success:.2f} {wall:.0f} s", flush=True)
            return True

    model.learn(total_timesteps=int(env["steps"]), callback=Every())
    return curve


def run_one(spec: dict[str, Any], env_name: str, learner_name: str, seed: int, out: Path) -> None:
    env, learner = spec["envs"][env_name], spec["learners"][learner_name]
    where = run_dir(out, env_name, learner_name, seed)
    where.mkdir(parents=True, exist_ok=True)
    settings = {k: v for k, v in learner.items() if k not in ("kind", "title")}
    started = time.perf_counter()
    if learner["kind"] == "herkit":
        curve = run_herkit(env, settings, seed, where, spec)
    else:
        curve = run_sb3(learner["kind"], env, settings, seed, spec)
    write_curve(where / "curve.csv", curve)
    meta = {"env": env, "learner": learner, "seed": seed, "seconds": round(time.perf_counter() - started, 1)}
    (where / "run.json").write_text(json.dumps(meta, indent=1) + "\n")


def write_curve(path: Path, curve: list[dict[str, float]]) -> None:
    lines = [",".join(CURVE_COLUMNS)] + [",".join(f"{row[c]:g}" for c in CURVE_COLUMNS) for row in curve]
    path.write_text("\n".join(lines) + "\n")


def read_curve(path: Path) -> list[dict[str, float]]:
    header, *rows = path.read_text().split()
    names = header.split(",")
    return [dict(zip(names, map(float, row.split(",")), strict=True)) for row in rows]


# ------------------------------------------------------------------------------------------- summary
def reaching(curve: list[dict[str, float]], level: float) -> dict[str, float] | None:
    """The first test point with success >= level."""
    return next((row for row in curve if row["success"] >= level), None)


def summarise_run(curve: list[dict[str, float]]) -> dict[str, Any]:
    out: dict[str, Any] = {"final": curve[-1]["success"] if curve else math.nan}
    out["last3"] = statistics.fmean(r["success"] for r in curve[-3:]) if curve else math.nan
    for level in THRESHOLDS:
        row = reaching(curve, level)
        out[f"steps_{level}"] = row["env_steps"] if row else None
        out[f"wall_{level}"] = row["wall_s"] if row else None
    out["steps"] = curve[-1]["env_steps"] if curve else 0
    out["wall"] = curve[-1]["wall_s"] if curve else 0
    return out


def summarise(spec: dict[str, Any], out: Path) -> dict[str, Any]:
    table: dict[str, Any] = {}
    for env_name in spec["envs"]:
        for learner_name in spec["learners"]:
            runs = {}
            for seed in spec["seeds"]:
                path = run_dir(out, env_name, learner_name, seed) / "curve.csv"
                if path.exists():
                    runs[seed] = summarise_run(read_curve(path))
            if not runs:
                continue
            median = {
                key: median_or_never([r[key] for r in runs.values()])
                for key in ("steps_0.5", "steps_0.9", "wall_0.5", "wall_0.9")
            }
            median["final"] = statistics.median(r["final"] for r in runs.values())
            median["last3"] = statistics.median(r["last3"] for r in runs.values())
            entry = {"env": env_name, "learner": learner_name, "runs": runs, "median": median}
            table[f"{env_name}/{learner_name}"] = entry
    return table


def fmt_steps(value: float | None) -> str:
    return "never" if value is None else f"{value / 1000:.0f}k"


def fmt_wall(value: float | None) -> str:
    return "-" if value is None else f"{value:.0f}"


def render(table: dict[str, Any]) -> str:
    head = (
        "| env | learner | seeds | steps to 0.5 | to 0.9 | wall to 0.5 (s) | to 0.9 (s) | final | last 3 "
        "| per seed: steps to 0.9, final |"
    )
    lines = [head, "|" + "---|" * 10]
    for entry in table.values():
        m, runs = entry["median"], entry["runs"]
        seeds = ", ".join(f"s{s} {fmt_steps(r['steps_0.9'])} {r['final']:.2f}" for s, r in runs.items())
        lines.append(
            f"| {entry['env']} | {entry['learner']} | {len(runs)} | {fmt_steps(m['steps_0.5'])} | "
            f"{fmt_steps(m['steps_0.9'])} | {fmt_wall(m['wall_0.5'])} | {fmt_wall(m['wall_0.9'])} | "
            f"{m['final']:.2f} | {m['last3']:.2f} | {seeds} |"
        )
    return "\n".join(lines)


def success_at(curve: list[dict[str, float]], steps: float) -> float | None:
    """The success of the last test at or before ``steps`` env steps (None before the first)."""
    tested = [row["success"] for row in curve if row["env_steps"] <= steps]
    return tested[-1] if tested else None


def median_curve(curves: list[list[dict[str, float]]], every: float, points: int) -> list[tuple[float, float]]:
    """The median over seeds at every ``every`` env steps (``points`` of them), each seed at its last
    test so far, where every seed has been tested and none ended more than ``every`` before: herkit's
    epochs on an env that ends on success hold a varying number of env steps, so its seeds' test
    points do not line up with each other or with SB3's."""
    out = []
    for steps in (every * k for k in range(1, points + 1)):
        values = [success_at(c, steps) for c in curves if c and c[-1]["env_steps"] > steps - every]
        if curves and len(values) == len(curves) and None not in values:
            out.append((steps, statistics.median(values)))
    return out


def plot(spec: dict[str, Any], out: Path, figure: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = [e for e in spec["envs"] if (out / "runs" / e).exists()]
    if not envs:
        return
    fig, axes = plt.subplots(2, len(envs), figsize=(4.2 * len(envs), 6.4), squeeze=False)
    colours = plt.get_cmap("tab10" if len(spec["figure"]) <= 10 else "tab20").colors
    legend: dict[str, Any] = {}  # one entry a line, from whichever panel it first appears in
    for column, env_name in enumerate(envs):
        top, bottom = axes[0][column], axes[1][column]
        every = eval_every(spec["envs"][env_name], spec)
        points = int(spec["envs"][env_name]["steps"]) // every
        for index, line in enumerate(spec["figure"]):
            learner_name = line["envs"].get(env_name, line["learner"])
            paths = [run_dir(out, env_name, learner_name, seed) / "curve.csv" for seed in spec["seeds"]]
            curves = [read_curve(path) for path in paths if path.exists()]
            colour = colours[index % len(colours)]
            for curve in curves:
                success = [r["success"] for r in curve]
                top.plot([r["env_steps"] / 1000 for r in curve], success, color=colour, lw=0.8, alpha=0.35)
                bottom.plot([r["wall_s"] for r in curve], success, color=colour, lw=1, alpha=0.7)
            median = median_curve(curves, every, points)
            if median:
                (drawn,) = top.plot([x / 1000 for x, _ in median], [y for _, y in median], color=colour, lw=2)
                legend.setdefault(line["label"], drawn)
        top.set_title(f"{env_name} ({spec['envs'][env_name]['id'].split(':')[-1]})", fontsize=9)  # BitFlip twice
        top.set_xlabel("env steps (thousands)")
        bottom.set_xlabel("wall time (s)")
        for ax in (top, bottom):
            ax.set_ylim(-0.02, 1.02)
            ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("test success (median bold, seeds thin)")
    axes[1][0].set_ylabel("test success, each seed")
    fig.legend(legend.values(), legend.keys(), loc="lower center", ncol=min(len(legend), 6), fontsize=8)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    figure.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(figure, dpi=110)


# ---------------------------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="benchmarks/generality.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("spec", type=Path)
    parser.add_argument("-o", "--out", type=Path, required=True, help="directory of the runs, JSON and table")
    parser.add_argument("--envs", nargs="*", help="only these envs of the spec (names of its [envs.NAME])")
    parser.add_argument("--learners", nargs="*", help="only these learners of the spec")
    parser.add_argument("--seeds", nargs="*", type=int, help="only these seeds")
    parser.add_argument("--no-train", action="store_true", help="summarise what is there, run nothing")
    parser.add_argument("--figure", type=Path, help="write the figure here (default OUT/generality.png)")
    parser.add_argument("--one", nargs=3, metavar=("ENV", "LEARNER", "SEED"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    try:
        return _main(args)
    except SpecError as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return 2


def _main(args: argparse.Namespace) -> int:
    spec = load_spec(args.spec)
    if args.one:
        run_one(spec, args.one[0], args.one[1], int(args.one[2]), args.out)
        return 0
    for name, chosen in (("envs", args.envs), ("learners", args.learners)):
        unknown = set(chosen or ()) - set(spec[name])
        if unknown:
            raise SpecError(f"not in {args.spec}'s {name}: {', '.join(sorted(unknown))}")
    if not args.no_train:
        todo = [
            (e, learner, s)
            for e in (args.envs or spec["envs"])
            for learner in (args.learners or spec["learners"])
            for s in (args.seeds or spec["seeds"])
            if not (run_dir(args.out, e, learner, s) / "curve.csv").exists()
        ]
        for index, (e, learner, s) in enumerate(todo, 1):
            print(f"[{index}/{len(todo)}] {e} {learner} s{s}", flush=True)
            command = [sys.executable, "-m", "herkit.lab.generality", str(args.spec), "-o", str(args.out)]
            command += ["--one", e, learner, str(s)]
            # the envs' modules (tests.goal_envs) import from the working directory, as with herkit train
            path = os.pathsep.join(p for p in (os.getcwd(), os.environ.get("PYTHONPATH", "")) if p)
            env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONPATH": path}
            code = subprocess.call(command, env=env)
            if code:
                print(f"  failed with status {code}; the next run goes on", flush=True)
    table = summarise(spec, args.out)
    if not table:
        raise SpecError(f"no finished runs under {args.out} (each run writes ENV/LEARNER/sSEED/curve.csv there)")
    text = render(table)
    print(text)
    (args.out / "generality.txt").write_text(text + "\n")
    (args.out / "generality.json").write_text(json.dumps(table, indent=1) + "\n")
    plot(spec, args.out, args.figure or args.out / "generality.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
