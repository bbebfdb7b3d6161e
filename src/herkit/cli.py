"""The ``herkit`` command line: train, eval.

User mistakes print one line, ``herkit: error: ...``, and exit with status 2;
training faults exit 1; Ctrl-C exits 130 and SIGTERM 143, after a checkpoint.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
import warnings
from pathlib import Path
from typing import Any

from herkit import __version__
from herkit.core.errors import EXIT_FAULT, EXIT_SIGINT, EXIT_SIGTERM, EXIT_USAGE, HerkitError, UsageError

# Old flags that still work, with a one-line warning (herkit.core.config converts them).
DEPRECATED_FLAGS = {
    "--env-processes": "rollout_processes",
    "--overlap": "overlap_rollouts",
    "--fast-obs": "fetch_fast_obs",
    "--replay-prob": "replay_prob",
    "--loss-weights": "loss_weights",
    "--fused-mlp": "fused_mlp",
}


def _add_config_flags(parser: argparse.ArgumentParser) -> None:
    import dataclasses
    import typing

    from herkit.core.config import AUTO, SECTIONS, Config

    defaults = Config()
    for section, cls in SECTIONS.items():
        group = parser.add_argument_group(f"{section} settings (config file section [{section}])")
        for f in dataclasses.fields(cls):
            flag = "--" + (f.metadata.get("flag") or f.name.replace("_", "-"))
            default = getattr(getattr(defaults, section), f.name)
            auto = f.metadata["auto"]
            shown = auto if default is AUTO else f"{default}; auto: {auto}" if auto else default
            help_text = f"{f.metadata['help']} [default: {shown}]".replace("%", "%%")
            if typing.get_type_hints(cls)[f.name] is bool:  # also a bool decided by resolve() (auto)
                group.add_argument(
                    flag, dest=f.name, action=argparse.BooleanOptionalAction, default=argparse.SUPPRESS, help=help_text
                )
            else:
                # Values are checked by config.validate, so every mistake reads the same way.
                group.add_argument(flag, dest=f.name, default=argparse.SUPPRESS, metavar=f.name.upper(), help=help_text)
    for flag, dest in DEPRECATED_FLAGS.items():
        if dest in ("overlap_rollouts", "fetch_fast_obs", "fused_mlp"):
            parser.add_argument(
                flag, dest=flag[2:].replace("-", "_"), action=argparse.BooleanOptionalAction,
                default=argparse.SUPPRESS, help=argparse.SUPPRESS,
            )  # fmt: skip
        else:
            parser.add_argument(
                flag, dest=flag[2:].replace("-", "_"), default=argparse.SUPPRESS, help=argparse.SUPPRESS
            )


def _policy_args(parser: argparse.ArgumentParser, episodes: int, episodes_help: str) -> None:
    """The arguments of every command that runs a trained policy: where it is and which episodes."""
    parser.add_argument("path", help="run directory or checkpoint file")
    parser.add_argument("--episodes", type=int, default=episodes, help=f"{episodes_help} (default {episodes})")
    parser.add_argument(
        "--checkpoint",
        choices=("best", "latest"),
        default="best",
        help="which checkpoint of a run directory (default best)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the episodes (default 0)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="herkit",
        description="Goal-conditioned RL with Hindsight Experience Replay (TD3, DDPG, SAC, TQC + HER) on the Fetch "
        "tasks, the Shadow Hand, PointMaze, or any Gymnasium goal env (--env MODULE:ID).",
    )
    parser.add_argument("--version", action="version", version=f"herkit {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    train = sub.add_parser(
        "train",
        help="train an agent",
        description=(
            "Train TD3+HER (the default), DDPG+HER, SAC+HER or TQC+HER (--algo). Defaults are the paper's recipe "
            "with OpenAI Baselines' HER semantics. "
            "Every setting below can also come from --config FILE (TOML or YAML); the command line wins."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    train.add_argument("--config", metavar="FILE", help="TOML or YAML file of settings (flat or by section)")
    train.add_argument(
        "--print-config",
        action="store_true",
        help="print the resolved config with a one-line explanation per field, then exit",
    )
    train.add_argument(
        "--resume", metavar="RUN_DIR", help="continue an interrupted or killed run from its last checkpoint"
    )
    _add_config_flags(train)

    ev = sub.add_parser(
        "eval",
        help="evaluate a trained policy on fresh seeds",
        description="Run deterministic episodes of a run's policy and print the success rate "
        "with a 95% (Wilson) confidence interval.",
    )
    _policy_args(ev, episodes=50, episodes_help="episodes to run")
    ev.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    ev.add_argument("--video", metavar="FILE", help="also render 3 episodes to FILE (.mp4, .gif or .png)")

    ex = sub.add_parser(
        "export",
        help="write a run's policy as one small file (actor, normaliser, env spec)",
        description="Write the deterministic policy of a run (its best checkpoint by default) as a small "
        "weights-only file, without optimiser state or replay buffer: loadable with herkit.load_policy, "
        "herkit eval, herkit render and herkit demos record.",
    )
    ex.add_argument("path", help="run directory or checkpoint file")
    ex.add_argument("--checkpoint", choices=("best", "latest"), default="best", help="which checkpoint (default best)")
    ex.add_argument("-o", "--out", required=True, help="output file, e.g. policy.pt")

    pl = sub.add_parser(
        "plot",
        help="learning curves of runs or a sweep",
        description="Test success (or any progress.csv column) per variant: mean with a 95% "
        "confidence band across seeds (or median and IQR), one panel per env. With 2-3 seeds a 95% "
        "t-interval spans most of [0, 1]: --per-seed (with --band none) shows the seeds themselves.",
    )
    pl.add_argument("paths", nargs="+", metavar="RUNS_OR_SWEEP", help="run directories, sweep directories or trees")
    pl.add_argument("-o", "--out", required=True, help="figure file: .png, .svg or .pdf")
    pl.add_argument("--x", choices=("epoch", "env_steps", "wall"), default="epoch", help="x axis (default epoch)")
    pl.add_argument("--metric", default="test/success_rate", help="progress.csv column (default test/success_rate)")
    pl.add_argument(
        "--band",
        choices=("ci", "iqr", "none"),
        default="ci",
        help="ci: mean and 95%% CI; iqr: median and IQR; none: the mean line only",
    )
    pl.add_argument("--per-seed", action="store_true", help="also draw each seed's curve as a thin line")
    pl.add_argument("--facet", action="store_true", help="one panel per env (needed when runs span envs)")

    rp = sub.add_parser("report", help="a table per env: final success, epochs to 50%%/90%%, AUC, wall time")
    rp.add_argument("paths", nargs="+", metavar="RUNS_OR_SWEEP")
    rp.add_argument("-o", "--out", default=None, help="also write the Markdown to this file")
    rp.add_argument("--metric", default="test/success_rate")
    rp.add_argument(
        "--reference", metavar="TOML", default=None,
        help='published numbers to show beside ours: [ENV] VARIANT = "..." (e.g. experiments/paper-reported.toml)',
    )  # fmt: skip

    sw = sub.add_parser(
        "sweep",
        help="run envs x variants x seeds as separate processes (resumable)",
        description="Run a sweep spec (TOML or YAML): each run a herkit train process, --jobs at a "
        "time, demo variants after their demonstrators. Run it again to resume.",
    )
    sw.add_argument("spec", help="sweep spec file, e.g. experiments/paper-small.toml")
    sw.add_argument("--jobs", type=int, default=None, help="runs at a time (default: the spec's, else the cores)")
    sw.add_argument("--out", default=None, help="sweep directory (default: the spec's, else runs/sweeps/NAME)")
    sw.add_argument("--dry-run", action="store_true", help="list the runs and their dependencies, then exit")
    sw.add_argument(
        "--seeds", type=int, nargs="+", default=None, help="only these of the spec's seeds (run a sweep in parts)"
    )
    sw.add_argument(
        "--variants",
        nargs="+",
        default=None,
        metavar="NAME",
        help="only these of the spec's variants, with the teachers they take demos from",
    )

    rd = sub.add_parser("render", help="video of a policy's deterministic episodes (offscreen, headless)")
    _policy_args(rd, episodes=3, episodes_help="episodes to render")
    rd.add_argument("-o", "--out", required=True, help="output: .mp4, .gif, or .png (first frame)")

    dm = sub.add_parser(
        "demos",
        help="record, inspect and import demonstration sets",
        description="Demo sets are Minari datasets (HDF5, no pickle); train on one with herkit train --demos PATH.",
    )
    dsub = dm.add_subparsers(dest="demos_command", metavar="ACTION")
    rec = dsub.add_parser(
        "record",
        help="record successful episodes of a trained policy",
        description="Run a run's (or checkpoint's) policy deterministically on fresh seeds and "
        "keep N successful episodes as a Minari dataset.",
    )
    _policy_args(rec, episodes=100, episodes_help="successful episodes to keep")
    rec.add_argument(
        "--max-attempts", type=int, default=None, help="give up after this many episodes (default 20 x --episodes)"
    )
    rec.add_argument("-o", "--out", default=None, help="output directory (default RUN/demos-CHECKPOINT-N)")
    info = dsub.add_parser("info", help="summarise a demo set")
    info.add_argument("path", help="Minari dataset directory or id, or a Baselines .npz (with --env)")
    info.add_argument("--env", default=None, help="env id of a Baselines .npz")
    info.add_argument("--allow-pickle", action="store_true", help="needed to read a Baselines .npz")
    info.add_argument("--json", action="store_true", help="print one JSON object")
    imp = dsub.add_parser(
        "import",
        help="convert an OpenAI Baselines demo .npz to a Minari dataset",
        description="Baselines demo files hold pickled Python objects; unpickling can run code "
        "hidden in the file, so importing needs --allow-pickle.",
    )
    imp.add_argument("file", help="the .npz file (keys obs, acs, info)")
    imp.add_argument("--env", required=True, help="env id the demos were recorded on")
    imp.add_argument("-o", "--out", required=True, help="output directory for the Minari dataset")
    imp.add_argument("--allow-pickle", action="store_true", help="trust the file's source and unpickle it")
    return parser


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    from herkit.core.config import field_table

    names = {name for _, name, _ in field_table()} | {flag[2:].replace("-", "_") for flag in DEPRECATED_FLAGS}
    return {k: v for k, v in vars(args).items() if k in names}


def cmd_train(args: argparse.Namespace) -> int:
    """``herkit train``: :func:`herkit.train` / :func:`herkit.resume` with the command line's settings."""
    from herkit.core.config import describe, load_file, make_config, resolve
    from herkit.core.envs import probe
    from herkit.runtime import api
    from herkit.runtime.signals import Interrupted

    say = lambda line: print(line, flush=True)  # noqa: E731  (herkit.train silences the ranks but 0)
    overrides = _overrides(args)
    run_dir = Path(args.resume) if args.resume else None
    try:
        if run_dir is not None:
            if args.config:
                raise UsageError("--resume takes the run's saved config; do not pass --config")
            run = api.continue_run(run_dir, overrides, argv=args.argv, echo=say)
        else:
            config = make_config({**(load_file(args.config) if args.config else {}), **overrides})
            if args.print_config:
                spec, _ = probe(config.env.env_id, config.env.env_kwargs)
                print(describe(resolve(config, spec)))
                return 0
            run = api.start(config, overrides, argv=args.argv, echo=say)
    except Interrupted as stopped:  # herkit.train said where its checkpoint is and how to continue
        return EXIT_SIGTERM if stopped.signum == signal.SIGTERM else EXIT_SIGINT
    return 0 if run is not None else EXIT_FAULT


def cmd_eval(args: argparse.Namespace) -> int:
    from herkit.lab.evaluate import evaluate
    from herkit.runtime.policies import load_policy

    if args.episodes <= 0:
        raise UsageError(f"--episodes must be > 0, got {args.episodes}")
    policy = load_policy(args.path, which=args.checkpoint)
    result = evaluate(policy, args.episodes, seed=args.seed)
    video = None
    if args.video:
        video = _render(policy, Path(args.video), 3, args.seed)
    if args.json:
        print(json.dumps({**result.to_dict(), "path": str(args.path), "checkpoint": args.checkpoint, "video": video}))
    else:
        print(result.summary())
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from herkit.runtime.policies import export_policy

    out = export_policy(Path(args.path), args.checkpoint, Path(args.out))
    print(f"wrote {out} ({out.stat().st_size / 1024:.0f} KB)")
    return 0


def _render(policy: Any, out: Path, episodes: int, seed: int) -> str:
    from herkit.lab.render import render_episodes, write_video

    frames, outcomes = render_episodes(policy, episodes, seed)
    write_video(frames, out)
    print(f"wrote {out}: {len(frames)} frames, {sum(outcomes)}/{len(outcomes)} episodes successful", file=sys.stderr)
    return str(out)


def cmd_plot(args: argparse.Namespace) -> int:
    from herkit.lab import results

    runs = results.find_runs(args.paths)
    data = results.curves(runs, args.metric, args.x, args.band, args.facet)
    out = results.plot(data, Path(args.out), args.metric, args.x, args.band, args.per_seed)
    groups = ", ".join(f"{env}: {v} (n={c.seeds})" for env, vs in data.items() for v, c in vs.items())
    print(f"wrote {out} ({groups})")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from herkit.lab import results

    rows = results.report(results.find_runs(args.paths), args.metric)
    reference = results.load_reference(args.reference) if args.reference else None
    text = results.report_markdown(rows, results.sweep_gaps(args.paths), reference)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from herkit.lab import sweep

    if args.jobs is not None and args.jobs <= 0:
        raise UsageError(f"--jobs must be > 0, got {args.jobs}")
    spec = sweep.load(
        Path(args.spec),
        Path(args.out) if args.out else None,
        args.jobs,
        log=lambda line: print(line, flush=True),
        seeds=args.seeds,
        variants_only=args.variants,
    )
    if args.dry_run:
        for r in spec.runs:
            after = f" (after {r.teacher.name})" if r.teacher else ""
            print(f"{r.name} -> {r.out}{after}")
        return 0
    print(f"sweep {args.spec}: {len(spec.runs)} runs, {spec.jobs} at a time, in {spec.out}", flush=True)

    def terminate(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    # `kill` stops the runs the way Ctrl-C does. SIGINT too is set here, not left to Python: a process
    # started in the background by a script inherits SIGINT ignored, and `kill -INT` would do nothing.
    signal.signal(signal.SIGTERM, terminate)
    signal.signal(signal.SIGINT, terminate)
    try:
        bad = sweep.run(spec)
    except KeyboardInterrupt:
        print(f"herkit: sweep interrupted; run `herkit sweep {args.spec}` again to resume", file=sys.stderr)
        return EXIT_SIGINT
    print(f"sweep finished: {len(spec.runs) - bad} of {len(spec.runs)} runs done; summary in {spec.out / 'sweep.json'}")
    return EXIT_FAULT if bad else 0


def cmd_render(args: argparse.Namespace) -> int:
    from herkit.runtime.policies import load_policy

    if args.episodes <= 0:
        raise UsageError(f"--episodes must be > 0, got {args.episodes}")
    _render(load_policy(args.path, which=args.checkpoint), Path(args.out), args.episodes, args.seed)
    return 0


def cmd_demos(args: argparse.Namespace) -> int:
    from herkit.core.envs import probe
    from herkit.data import demos

    if args.demos_command == "record":
        if args.episodes <= 0:
            raise UsageError(f"--episodes must be > 0, got {args.episodes}")
        start = time.perf_counter()
        path = Path(args.path)
        from herkit.lab.recording import record_checkpoint

        recorded, attempts, spec = record_checkpoint(path, args.checkpoint, args.episodes, args.seed, args.max_attempts)
        source = path if path.is_dir() else path.parent
        out = Path(args.out) if args.out else source / f"demos-{args.checkpoint}-{args.episodes}"
        demos.save(recorded, out, spec)
        print(
            f"recorded {recorded.n_episodes} successful episodes in {attempts} attempts "
            f"({recorded.n_episodes / attempts:.1%} success, {time.perf_counter() - start:.1f} s); wrote {out}"
        )
        return 0
    if args.demos_command == "info":
        reward_fn = probe(args.env)[1] if args.env else None
        demo_set = demos.load(args.path, args.allow_pickle, args.env, reward_fn)
        if args.json:
            print(
                json.dumps(
                    {
                        "env_id": demo_set.env_id,
                        "episodes": demo_set.n_episodes,
                        "transitions": demo_set.n_transitions,
                        "success_share": float(demo_set.success.mean()),
                        "epochs": sorted({int(e) for e in demo_set.epochs}),
                        "metadata": demo_set.metadata,
                    },
                    default=str,
                )
            )
        else:
            print(demo_set.summary())
        return 0
    if args.demos_command == "import":
        spec, reward_fn = probe(args.env)
        demo_set = demos.load(args.file, args.allow_pickle, args.env, reward_fn)
        demos.check(demo_set, spec, source=args.file)
        demos.save(demo_set, Path(args.out), spec)
        print(f"imported {demo_set.n_episodes} episodes of {args.env} from {args.file}; wrote {args.out}")
        return 0
    raise UsageError("herkit demos needs an action: record, info or import (see herkit demos --help)")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # what `--processes N` relaunches
    if args.command is None:
        parser.print_help()
        return EXIT_USAGE
    warnings.formatwarning = lambda msg, cat, *a, **k: f"herkit: warning: {msg}\n"  # type: ignore[assignment]
    commands = {
        "train": cmd_train,
        "eval": cmd_eval,
        "export": cmd_export,
        "demos": cmd_demos,
        "plot": cmd_plot,
        "report": cmd_report,
        "render": cmd_render,
        "sweep": cmd_sweep,
    }
    try:
        return commands[args.command](args)
    except HerkitError as exc:  # bad input (exit 2) or a fault (exit 1), as one line
        print(f"herkit: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("herkit: interrupted", file=sys.stderr)
        return EXIT_SIGINT
    except BrokenPipeError:  # `herkit report ... | head`: the reader left; say nothing more
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
