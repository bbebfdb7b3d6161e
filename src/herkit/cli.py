"""The ``herkit`` command line: train, eval.

User mistakes print one line, ``herkit: error: ...``, and exit with status 2;
training faults exit 1; Ctrl-C exits 130 and SIGTERM 143, after a checkpoint.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path
from typing import Any

from herkit import __version__

EXIT_USAGE, EXIT_FAULT, EXIT_SIGINT, EXIT_SIGTERM = 2, 1, 130, 143
# Settings that may change when a run is resumed (they do not change what is learned).
RESUMABLE_OVERRIDES = {"epochs", "device", "threads"}


class UsageError(Exception):
    pass


def _add_config_flags(parser: argparse.ArgumentParser) -> None:
    import dataclasses

    from herkit.config import SECTIONS, Config

    defaults = Config()
    for section, cls in SECTIONS.items():
        group = parser.add_argument_group(f"{section} settings (config file section [{section}])")
        for f in dataclasses.fields(cls):
            flag = "--" + (f.metadata.get("flag") or f.name.replace("_", "-"))
            default = getattr(getattr(defaults, section), f.name)
            shown = "env/algo dependent" if default is None else default
            help_text = f"{f.metadata['help']} [default: {shown}]"
            if isinstance(default, bool):
                group.add_argument(
                    flag, dest=f.name, action=argparse.BooleanOptionalAction, default=argparse.SUPPRESS, help=help_text
                )
            else:
                # Values are checked by config.validate, so every mistake reads the same way.
                group.add_argument(flag, dest=f.name, default=argparse.SUPPRESS, metavar=f.name.upper(), help=help_text)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="herkit",
        description="Goal-conditioned RL with Hindsight Experience Replay (DDPG+HER, TD3+HER) on the Fetch tasks.",
    )
    parser.add_argument("--version", action="version", version=f"herkit {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    train = sub.add_parser(
        "train",
        help="train an agent",
        description=(
            "Train DDPG+HER or TD3+HER. Defaults are the paper's recipe with OpenAI Baselines' HER semantics. "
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
        "with a 95%% (Wilson) confidence interval.",
    )
    ev.add_argument("path", help="run directory or checkpoint file")
    ev.add_argument("--episodes", type=int, default=50, help="episodes to run (default 50)")
    ev.add_argument("--seed", type=int, default=0, help="seed of the evaluation episodes (default 0)")
    ev.add_argument(
        "--checkpoint",
        choices=("best", "latest"),
        default="best",
        help="which checkpoint of a run directory (default best)",
    )
    ev.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    return parser


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    from herkit.config import field_table

    names = {name for _, name, _ in field_table()}
    return {k: v for k, v in vars(args).items() if k in names}


def cmd_train(args: argparse.Namespace) -> int:
    from herkit.config import describe, load_file, make_config, resolve
    from herkit.envs import probe
    from herkit.train import Interrupted, Trainer, default_run_dir, load_resume_state

    overrides = _overrides(args)
    if args.resume:
        if args.config:
            raise UsageError("--resume takes the run's saved config; do not pass --config")
        fixed = sorted(set(overrides) - RESUMABLE_OVERRIDES)
        if fixed:
            raise UsageError(
                f"--resume cannot change {', '.join(fixed)} (only {', '.join(sorted(RESUMABLE_OVERRIDES))})"
            )
        run_dir = Path(args.resume)
        saved, state = load_resume_state(run_dir)
        config = make_config({**_flat(saved), **overrides})
        trainer = Trainer(config, run_dir, resume_state=state)
        print(f"resuming {run_dir} after epoch {trainer.progress.epoch} (cycle {trainer.progress.cycle})", flush=True)
    else:
        file_overrides = load_file(args.config) if args.config else {}
        config = make_config({**file_overrides, **overrides})
        if args.print_config:
            spec, _ = probe(config.env.env_id)
            print(describe(resolve(config, spec.horizon)))
            return 0
        run_dir = Path(config.train.out) if config.train.out else default_run_dir(config)
        if (run_dir / "checkpoints" / "latest.pt").exists():
            raise UsageError(f"{run_dir} already holds a run; use --resume {run_dir} or another --out")
        trainer = Trainer(config, run_dir)
    trainer.write_run_files()
    cfg = trainer.config
    print(
        f"herkit {__version__}: {cfg.agent.algo.upper()}+HER on {cfg.env.env_id}, {cfg.train.epochs} epochs x "
        f"{cfg.train.cycles} cycles, workers {cfg.train.workers} (batch {cfg.total_batch_size}), "
        f"device {trainer.device}, seed {cfg.train.seed}\nrun directory: {run_dir}",
        flush=True,
    )
    try:
        rows = trainer.run()
    except Interrupted as stop:
        print(
            f"stopped by {stop}; checkpoint written to {run_dir / 'checkpoints' / 'latest.pt'}; "
            f"continue with: herkit train --resume {run_dir}",
            file=sys.stderr,
        )
        return EXIT_SIGTERM if stop.signum == 15 else EXIT_SIGINT
    if rows:
        best = max(rows, key=lambda r: r["test/success_rate"])
        print(
            f"done: final test success {rows[-1]['test/success_rate']:.3f}, best {best['test/success_rate']:.3f} "
            f"(epoch {best['epoch']}), {rows[-1]['wall_s']:.0f} s; run written to {run_dir}"
        )
    return 0


def _flat(config: Any) -> dict[str, Any]:
    return {k: v for section in config.to_dict().values() for k, v in section.items()}


def cmd_eval(args: argparse.Namespace) -> int:
    from herkit import load_policy
    from herkit.evaluate import evaluate

    if args.episodes <= 0:
        raise UsageError(f"--episodes must be > 0, got {args.episodes}")
    policy = load_policy(args.path, which=args.checkpoint)
    result = evaluate(policy, args.episodes, seed=args.seed)
    if args.json:
        print(json.dumps({**result.to_dict(), "path": str(args.path), "checkpoint": args.checkpoint}))
    else:
        print(result.summary())
    return 0


def main(argv: list[str] | None = None) -> int:
    from herkit.checkpoint import CheckpointError
    from herkit.config import ConfigError
    from herkit.envs import EnvError
    from herkit.rollout import WorkerError
    from herkit.train import TrainingError

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return EXIT_USAGE
    warnings.formatwarning = lambda msg, cat, *a, **k: f"herkit: warning: {msg}\n"  # type: ignore[assignment]
    try:
        return cmd_train(args) if args.command == "train" else cmd_eval(args)
    except (UsageError, ConfigError, EnvError, CheckpointError) as exc:
        print(f"herkit: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (TrainingError, WorkerError) as exc:
        print(f"herkit: error: {exc}", file=sys.stderr)
        return EXIT_FAULT
    except KeyboardInterrupt:
        print("herkit: interrupted", file=sys.stderr)
        return EXIT_SIGINT


if __name__ == "__main__":
    sys.exit(main())
