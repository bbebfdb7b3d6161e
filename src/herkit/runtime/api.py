"""Training from Python: :func:`train` and :func:`resume`, which ``herkit train`` calls too.

Everything a run needs around the trainer is here, once: settings from keywords (or a config file)
over the preset, a run directory that holds no run yet, its lock (a second process on the same
directory is refused), the resume checks (only settings that do not change what is learned may
change), the relaunch as N ranks for ``processes > 1`` (or a run trained that way), Ctrl-C and
SIGTERM as a request to stop at the next cycle boundary after a checkpoint, and a per-epoch
callback that can stop the run. ::

    import herkit

    run = herkit.train("FetchPush-v4", epochs=20, out="runs/push", algo="td3")
    run.rows[-1]["test/success_rate"], run.policy, run.path
    run = herkit.resume("runs/push", epochs=30)

``env`` is a registered id (``MODULE:ID`` imports MODULE first), or a factory: a callable that
returns a goal env with its time limit, e.g. ``gymnasium.wrappers.TimeLimit(MyEnv(), 50)``. The
run's config.json records a factory as ``module:qualname``; rollout processes and ``resume`` make
the env again from that name, so a factory that the other processes should find lives in an
importable module (one defined in a notebook works in the notebook's own process).
"""

from __future__ import annotations

import contextlib
import json
import signal
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from herkit import __version__
from herkit.agents.policy import Policy
from herkit.core import registry
from herkit.core.config import Config, as_argv, flat, from_dict, load_file, make_config, resolve, resumable_fields
from herkit.core.envs import probe, register_factory
from herkit.core.errors import FaultError, UsageError
from herkit.runtime import distributed
from herkit.runtime.distributed import World
from herkit.runtime.logger import read_progress
from herkit.runtime.policies import load_policy
from herkit.runtime.rundir import RunDir, default_run_dir
from herkit.runtime.signals import Interrupted, stop_on_signals
from herkit.runtime.state import load_resume_state, processes_of
from herkit.runtime.trainer import EpochCallback, Trainer

Echo = Callable[[str], None]
EnvLike = str | Callable[..., Any]


@dataclass(frozen=True)
class Run:
    """A finished (or stopped) run: its directory, resolved config, progress rows and latest policy."""

    path: Path
    config: Config
    rows: list[dict[str, Any]]
    policy: Policy

    @property
    def final_success(self) -> float:
        """The last epoch's test success rate (NaN before any epoch)."""
        return float(self.rows[-1]["test/success_rate"]) if self.rows else float("nan")


class RankFailed(FaultError):
    """A rank of a relaunched multi-process run failed; its own message came before this one."""

    def __init__(self, code: int) -> None:
        super().__init__(f"a training process exited with status {code} (its message is above)")
        self.exit_code = code


def env_id_of(env: EnvLike) -> str:
    """The id a run records for ``env``: the id itself, or a factory's ``module:qualname`` (registered)."""
    return env if isinstance(env, str) else register_factory(env)


def train(
    env: EnvLike | None = None,
    *,
    out: str | Path | None = None,
    config: str | Path | None = None,
    callback: EpochCallback | None = None,
    verbose: bool = True,
    **settings: Any,
) -> Run:
    """Train a new run. ``settings``: any config field by name (``algo="sac"``, ``epochs=20``,
    ``env_kwargs={...}``), over ``config`` (a TOML / YAML file) over the preset they name.
    ``callback(row, policy)`` runs after each epoch's checkpoint; returning False stops the run there
    (``resume`` continues it). Ctrl-C stops at the next cycle boundary after a checkpoint and raises
    :class:`herkit.runtime.signals.Interrupted`."""
    overrides = dict(settings)
    if env is not None:
        overrides["env_id"] = env_id_of(env)
    if out is not None:
        overrides["run_dir"] = str(out)
    file_settings = load_file(config) if config is not None else {}
    return start(make_config({**file_settings, **overrides}), overrides, callback=callback, echo=_echo(verbose))


def resume(
    path: str | Path,
    *,
    env: Callable[..., Any] | None = None,
    callback: EpochCallback | None = None,
    verbose: bool = True,
    **settings: Any,
) -> Run:
    """Continue a run from its latest checkpoint, exactly as if it had not stopped. ``settings``: only
    those that do not change what is learned (``epochs``, ``stop_at_success``, ``threads``, ``device``,
    ``rollout_processes``). ``env``: the factory of a run trained on one that is not importable."""
    if env is not None:
        register_factory(env)
    return continue_run(Path(path), settings, callback=callback, echo=_echo(verbose))


def _echo(verbose: bool) -> Echo:
    return (lambda line: print(line, flush=True)) if verbose else _silent


def _silent(line: str) -> None:
    pass


def start(
    config: Config,
    overrides: dict[str, Any],
    *,
    argv: list[str] | None = None,
    callback: EpochCallback | None = None,
    echo: Echo = print,
) -> Run:
    """Train ``config`` in a new run directory (the CLI's ``herkit train``). ``overrides``: the settings
    given (what a relaunch as ranks passes on); ``argv``: the command line, recorded in config.json."""
    with _world(config.train.device) as world:
        echo = echo if world.main else _silent
        # Rank 0 names the run (the default name has a time stamp); the others write under it too.
        chosen = config.train.run_dir
        run_dir = distributed.broadcast_object(Path(chosen) if chosen else default_run_dir(config))
        refuse_existing_run(run_dir)
        if world.size == 1 and config.train.processes > 1:
            spec, _ = probe(config.env.env_id, config.env.env_kwargs)  # bad settings fail here, not in every rank
            resolve(config, spec)
            return _relaunch(config.train.processes, ["train", *as_argv(overrides), "--out", str(run_dir)], run_dir)
        with contextlib.ExitStack() as held:
            trainer = Trainer(config, run_dir, world=world, echo=echo)
            if world.main:
                held.enter_context(RunDir(run_dir).lock())
                refuse_existing_run(run_dir)  # again: another process may have started it since
                trainer.write_run_files(argv)
            return _run(trainer, world, callback, echo)


def continue_run(
    run_dir: Path,
    overrides: dict[str, Any],
    *,
    argv: list[str] | None = None,
    callback: EpochCallback | None = None,
    echo: Echo = print,
) -> Run:
    """Resume ``run_dir`` with ``overrides`` of its resumable settings (the CLI's ``--resume``)."""
    allowed = resumable_fields()
    fixed = sorted(set(overrides) - allowed)
    if fixed:
        raise UsageError(f"--resume cannot change {', '.join(fixed)} (only {', '.join(sorted(allowed))})")
    run = RunDir(run_dir)
    if run_dir.is_dir() and not run.has_checkpoint() and run.config_json.is_file():
        # Stopped before its first epoch ended (a kill -9, a failed first write): nothing to resume
        # but its settings. It starts again from them, the same run it would have been.
        saved = from_dict(json.loads(run.config_json.read_text())["config"])
        config = make_config({**flat(saved), **overrides, "run_dir": str(run_dir)}, quiet=True, saved=True)
        echo(f"{run_dir} has no checkpoint yet (it stopped before its first epoch ended): starting it again")
        return start(config, flat(config), argv=argv, callback=callback, echo=echo)
    with _world(overrides.get("device", "auto")) as world:
        echo = echo if world.main else _silent
        if world.size == 1 and (n := processes_of(run_dir)) > 1:  # a --processes run: start its ranks again
            return _relaunch(n, ["train", "--resume", str(run_dir), *as_argv(overrides)], run_dir)
        with contextlib.ExitStack() as held:
            if world.main:  # before loading anything: a second resume of a run still training stops here
                held.enter_context(RunDir(run_dir).lock())
            saved, state = load_resume_state(run_dir, world)
            config = make_config({**flat(saved), **overrides}, quiet=True, saved=True)
            trainer = Trainer(config, run_dir, resume_state=state, world=world, echo=echo)
            echo(f"resuming {run_dir} after epoch {trainer.progress.epoch} (cycle {trainer.progress.cycle})")
            if world.main:
                trainer.write_run_files(argv)
            return _run(trainer, world, callback, echo)


def refuse_existing_run(run_dir: Path) -> None:
    if RunDir(run_dir).has_checkpoint():
        raise UsageError(f"{run_dir} already holds a run; use --resume {run_dir} or another --out")


@contextlib.contextmanager
def _world(device: str) -> Iterator[World]:
    """Several processes under torchrun (or a relaunch), else one; the process group closed at the end."""
    world = distributed.from_env()
    if world.size > 1:
        distributed.init(world, distributed.device_for(world, device or "auto"))
    clean = False
    try:
        yield world
        clean = True
    finally:
        distributed.shutdown(clean)


def _run(trainer: Trainer, world: World, callback: EpochCallback | None, echo: Echo) -> Run:
    cfg = trainer.config
    processes = f", {world.size} processes" if world.size > 1 else ""
    preset = f", preset {cfg.train.preset}" if cfg.train.preset != "paper" else ""
    her = cfg.her
    mix = f"lambda {her.n_step_lambda}" if her.n_step_mix == "lambda" else "uncorrected"
    n_step = f"{her.n_step}-step targets ({mix}), " if her.n_step > 1 else ""
    changed = registry.departures(cfg.agent)
    learner = registry.get(cfg.agent.algo).title + "+HER" + (f" ({', '.join(changed)})" if changed else "")
    echo(
        f"herkit {__version__}: {learner} on {cfg.env.env_id}, {cfg.train.epochs} "
        f"epochs x {cfg.train.cycles} cycles, workers {cfg.train.workers} (batch {cfg.total_batch_size}{processes}), "
        f"targets {cfg.agent.polyak} each {cfg.agent.target_update.replace('_', ' ')}, {n_step}"
        f"{cfg.agent.precision}{trainer.precision_note}{preset}, device {trainer.device}, seed {cfg.train.seed}\n"
        f"run directory: {trainer.paths.path}"
    )
    try:
        with stop_on_signals(echo=echo) as stop:
            rows = trainer.run(stop, on_epoch=callback)
    except Interrupted as stopped:
        stopped.run_dir = trainer.paths.path
        if world.main:
            print(
                f"stopped by {stopped}; checkpoint written to {trainer.paths.latest()}; "
                f"continue with: herkit train --resume {trainer.paths.path} (or herkit.resume)",
                file=sys.stderr,
                flush=True,
            )
        raise
    if rows:
        best = max(reversed(rows), key=lambda r: r["test/success_rate"])  # the latest of ties, as best.pt
        if trainer.solved():
            echo(f"reached test success {cfg.train.stop_at_success} at epoch {rows[-1]['epoch']}: stopping")
        elif trainer.stopped_by_callback:
            echo(f"the callback stopped the run after epoch {rows[-1]['epoch']}")
        echo(
            f"done: final test success {rows[-1]['test/success_rate']:.3f}, best {best['test/success_rate']:.3f} "
            f"(epoch {best['epoch']}), {rows[-1]['wall_s']:.0f} s; run written to {trainer.paths.path}"
        )
    return Run(trainer.paths.path, cfg, rows, trainer.policy)


def _relaunch(n: int, argv: list[str], run_dir: Path) -> Run:
    """Run ``herkit ARGV`` as ``n`` ranks; the finished run as it is on disk."""
    code = distributed.launch(n, argv)
    if code in (128 + signal.SIGINT, 128 + signal.SIGTERM):
        raise Interrupted(code - 128, announced=True)
    if code:
        raise RankFailed(code)
    return load_run(run_dir)


def load_run(run_dir: str | Path) -> Run:
    """A run as it is on disk: its config, progress rows and latest policy."""
    run = RunDir(Path(run_dir))
    config = from_dict(json.loads(run.config_json.read_text())["config"])
    rows = read_progress(run.progress) if run.progress.exists() else []
    return Run(run.path, config, rows, load_policy(run.path, which="latest"))


__all__ = ["Run", "load_run", "resume", "train"]
