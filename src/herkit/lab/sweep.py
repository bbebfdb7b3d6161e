"""Sweeps: envs x variants x seeds as separate ``herkit train`` processes, with demo dependencies.

A spec (TOML or YAML)::

    [sweep]
    envs = ["FetchPickAndPlace-v4"]
    seeds = [1, 2]
    [defaults]            # settings for every run (any herkit train setting)
    workers = 2
    epochs = 10
    [variants.td3]
    algo = "td3"
    [variants.td3-demos]  # learns from the td3 run of the same env and seed
    algo = "td3"
    demos_from = "td3"
    [variants.td3-demos-converged]  # ... from 100 successes of that run's final policy
    algo = "td3"
    demos_from = "td3"
    demos_record = 100    # herkit demos record TEACHER --episodes 100 --checkpoint latest

Runs go to ``OUT/ENV/VARIANT/sSEED`` (ENV with ':' and '/' as '_'). A variant named in some ``demos_from``
records its demos (``record_demos``: every successful test episode while it trains), and its
students start when it finishes; a student with ``demos_record = N`` learns instead from N
successful episodes of the teacher's final policy (``demos_checkpoint = "best"`` for its best),
recorded just before the student starts.
Running the same sweep again skips finished runs and resumes interrupted ones.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from herkit.core.config import PRESETS, ConfigError, flatten, make_config, toml_value
from herkit.core.errors import EXIT_SIGINT, EXIT_SIGTERM, HerkitError
from herkit.core.machine import CORES_VARIABLE, available_cores
from herkit.runtime.logger import read_progress
from herkit.runtime.rundir import RunDir

RUN_INFO = "sweep_run.json"
# Exit statuses of a training stopped by SIGINT / SIGTERM: herkit train's own, or the signal's.
STOPPED_BY_SIGNAL = (EXIT_SIGINT, EXIT_SIGTERM, -signal.SIGINT, -signal.SIGTERM)
# The states a run ends in without being done (its students are skipped; the sweep's exit is 1).
NOT_DONE = ("failed", "skipped", "interrupted")
SWEEP_KEYS = ("demos_from", "demos_record", "demos_checkpoint")  # a variant's keys that are not train settings


class SweepError(HerkitError, ValueError):
    """A spec mistake: unknown env or setting, a missing or cyclic demo dependency (user-facing)."""


@dataclass
class SweepRun:
    env_id: str
    variant: str
    seed: int
    out: Path
    settings: dict[str, Any]
    target: int = 0  # epochs the run should reach (from its settings)
    stop_at_success: float | None = None  # or stop once test success reaches this
    teacher: SweepRun | None = None
    state: str = "queued"  # queued, running, done, failed, skipped, interrupted
    message: str = ""
    record: tuple[int, str] | None = None  # (episodes, checkpoint) to record from the teacher first
    started: float | None = None
    ended: float | None = None
    process: Any = None
    resumed: bool = False

    @property
    def name(self) -> str:
        return f"{self.env_id}/{self.variant}/s{self.seed}"

    def epochs_done(self) -> int:
        try:
            lines = (self.out / "progress.csv").read_text().strip().splitlines()
        except OSError:
            return 0
        return max(0, len(lines) - 1)

    def finished(self) -> bool:
        """All target epochs done, or stopped on reaching ``stop_at_success``."""
        if self.epochs_done() >= self.target:
            return True
        if self.stop_at_success is None:
            return False
        try:
            rows = read_progress(self.out / "progress.csv")
        except OSError:
            return False
        return bool(rows) and rows[-1]["test/success_rate"] >= self.stop_at_success

    def last_success(self) -> str:
        try:
            lines = (self.out / "progress.csv").read_text().strip().splitlines()
            header, last = lines[0].split(","), lines[-1].split(",")
            return f"{float(last[header.index('test/success_rate')]):.2f}" if len(lines) > 1 else "-"
        except (OSError, ValueError, IndexError):
            return "-"


@dataclass
class Sweep:
    runs: list[SweepRun]
    out: Path
    jobs: int
    spec_path: Path
    log: Callable[[str], None] = field(default=print)
    in_sb3_epochs: frozenset[str] = frozenset()  # [protocol]: variants the time-to-solve protocol judges in SB3 epochs

    def ready(self, run: SweepRun) -> bool:
        return run.teacher is None or run.teacher.state == "done"


def env_dir_name(env_id: str) -> str:
    """A run directory name for an env id: ``mypkg.envs:Goal-v0`` -> ``mypkg.envs_Goal-v0`` (no ':' or '/')."""
    return re.sub(r"[^-.\w]", "_", env_id)


def _read_spec(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise SweepError(f"sweep spec not found: {path}")
    try:
        if path.suffix == ".toml":
            return tomllib.loads(path.read_text())
        if path.suffix in (".yaml", ".yml"):
            import yaml

            return yaml.safe_load(path.read_text()) or {}
    except Exception as exc:
        raise SweepError(f"cannot parse {path}: {str(exc).splitlines()[0]}") from None
    raise SweepError(f"sweep spec must be .toml or .yaml: {path}")


def _targets(settings: dict[str, Any]) -> tuple[int, float | None]:
    train = make_config(settings).train
    return int(train.epochs), train.stop_at_success


def _variant_settings(defaults: dict[str, Any], name: str, variant: dict[str, Any]) -> dict[str, Any]:
    """A variant's flat settings over the spec's [defaults]. A preset the variant names sits between
    the two, as on the command line (defaults < preset < file < flags): with `algo = "td3"` in
    [defaults], `preset = "fast"` in a variant still gives that variant the preset's TQC."""
    own = flatten({k: x for k, x in variant.items() if k not in SWEEP_KEYS}, source=name)
    under = PRESETS.get(str(own["preset"]), {}) if "preset" in own else {}
    return {**defaults, **under, **own}


def load(
    path: Path,
    out: Path | None = None,
    jobs: int | None = None,
    log: Callable[[str], None] = print,
    seeds: list[int] | None = None,
    variants_only: list[str] | None = None,
) -> Sweep:
    """Parse and check a spec: every env exists, every setting is known, demo dependencies are acyclic.
    ``seeds``: only these of the spec's seeds; ``variants_only``: only these variants and the teachers
    they take demos from (a sweep run in parts; each run's settings are those of the whole spec)."""
    from herkit.core.envs import EnvError, probe

    spec = _read_spec(path)
    head = spec.get("sweep", {})
    unknown = set(spec) - {"sweep", "defaults", "variants", "protocol"}
    if unknown:
        raise SweepError(
            f"{path}: unknown section(s) {', '.join(sorted(unknown))} (use sweep, defaults, variants, protocol)"
        )
    envs, variants = head.get("envs"), spec.get("variants", {})
    in_sb3_epochs = _protocol(path, spec.get("protocol", {}), variants)
    if seeds is not None:
        missing = sorted(set(seeds) - set(head.get("seeds", [0])))
        if missing:
            raise SweepError(f"{path}: seeds {missing} are not among the spec's seeds {head.get('seeds', [0])}")
    seeds = seeds if seeds is not None else head.get("seeds", [0])
    if not envs or not isinstance(envs, list):
        raise SweepError(f"{path}: [sweep] needs envs = [...]")
    if not variants:
        raise SweepError(f"{path}: no [variants.NAME] tables")
    defaults = flatten(spec.get("defaults", {}), source=str(path))
    teachers = {name: v.get("demos_from") for name, v in variants.items() if v.get("demos_from")}
    for name, v in variants.items():
        if ("demos_record" in v or "demos_checkpoint" in v) and "demos_from" not in v:
            raise SweepError(f"{path}: variant {name!r} has demos_record but no demos_from")
        episodes, which = v.get("demos_record", 1), v.get("demos_checkpoint", "latest")
        if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes <= 0:
            raise SweepError(f"{path}: variant {name!r}: demos_record must be a number of episodes > 0")
        if which not in ("best", "latest"):
            raise SweepError(f"{path}: variant {name!r}: demos_checkpoint must be best or latest")
    for name, teacher in teachers.items():
        if teacher not in variants:
            raise SweepError(f"{path}: variant {name!r} takes demos from unknown variant {teacher!r}")
    for name in teachers:  # follow demos_from chains; a revisit is a cycle
        seen, node = [name], teachers.get(name)
        while node is not None:
            if node in seen:
                raise SweepError(f"{path}: demo dependency cycle {' -> '.join([*seen, node])}")
            seen.append(node)
            node = teachers.get(node)
    for name, v in variants.items():
        try:
            make_config(_variant_settings(defaults, name, v))
        except ConfigError as exc:
            raise SweepError(f"{path}: variant {name!r}: {exc}") from None
    wanted = set(variants)
    if variants_only is not None:
        strangers = sorted(set(variants_only) - set(variants))
        if strangers:
            raise SweepError(f"{path}: variants {strangers} are not among the spec's {sorted(variants)}")
        wanted = set()
        for name in variants_only:  # a student needs its teacher's run, and that one its own
            chain: str | None = name
            while chain is not None and chain not in wanted:
                wanted.add(chain)
                chain = teachers.get(chain)
    out = out or Path(head.get("out", Path("runs") / "sweeps" / path.stem))
    dirs: dict[str, str] = {}
    for env in envs:  # 'a:b' and 'a_b' would share a directory
        other = dirs.setdefault(env_dir_name(env), env)
        if other != env:
            raise SweepError(f"{path}: env ids {other!r} and {env!r} would share the run directory {env_dir_name(env)}")
    runs: dict[tuple[str, str, int], SweepRun] = {}
    order = sorted(variants, key=lambda n: n in teachers)  # teachers first
    for env in envs:
        for seed in seeds:
            for name in order:
                settings = {**_variant_settings(defaults, name, variants[name]), "env_id": env, "seed": int(seed)}
                epochs, stop_at = _targets(settings)
                where = out / env_dir_name(env) / name / f"s{seed}"
                run = SweepRun(env, name, int(seed), where, settings, epochs, stop_at)
                recorders = [n for n, t in teachers.items() if t == name and "demos_record" not in variants[n]]
                if recorders:
                    run.settings["record_demos"] = True
                if name in teachers:
                    run.teacher = runs[(env, teachers[name], int(seed))]
                    source = RunDir(run.teacher.out).demos
                    if "demos_record" in variants[name]:
                        episodes, which = (
                            variants[name]["demos_record"],
                            variants[name].get("demos_checkpoint", "latest"),
                        )
                        run.record = (int(episodes), str(which))
                        source = run.teacher.out / f"demos-{which}-{episodes}"
                    run.settings["dataset"] = str(source)
                runs[(env, name, int(seed))] = run
    chosen = [run for run in runs.values() if run.variant in wanted]
    made: set[str] = set()
    for run in chosen:  # each env with its kwargs made once now: a bad id or kwargs fail here, not in every run
        kwargs = make_config(run.settings, quiet=True).env.env_kwargs
        key = json.dumps([run.env_id, kwargs], sort_keys=True)
        if key not in made:
            try:
                probe(run.env_id, kwargs)
            except EnvError as exc:
                raise SweepError(f"{path}: {exc}") from None
            made.add(key)
    return Sweep(chosen, out, jobs or int(head.get("jobs", available_cores())), path, log, in_sb3_epochs)


def _protocol(path: Path, protocol: Any, variants: dict[str, Any]) -> frozenset[str]:
    """The spec's [protocol] table, read by the time-to-solve protocol (herkit.lab.solve) and ignored by
    the sweep itself: ``in_sb3_epochs``, the variants judged in SB3 epochs instead of epochs."""
    if not isinstance(protocol, dict) or set(protocol) - {"in_sb3_epochs"}:
        raise SweepError(f"{path}: [protocol] takes only in_sb3_epochs = [variant names]")
    names = protocol.get("in_sb3_epochs", [])
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise SweepError(f"{path}: [protocol] in_sb3_epochs must be a list of variant names")
    strangers = sorted(set(names) - set(variants))
    if strangers:
        raise SweepError(f"{path}: [protocol] in_sb3_epochs names {strangers}, not among the spec's variants")
    return frozenset(names)


def _command(run: SweepRun) -> list[str]:
    base = [sys.executable, "-m", "herkit", "train"]
    if RunDir(run.out).has_checkpoint():
        run.resumed = True
        return [*base, "--resume", str(run.out), "--epochs", str(run.target)]
    config = run.out / "sweep_config.toml"
    lines = [f"{k} = {toml_value(v)}" for k, v in run.settings.items() if v is not None]
    config.write_text("\n".join(lines) + "\n")
    return [*base, "--config", str(config), "--out", str(run.out)]


def _record_demos(run: SweepRun, log: Any) -> str | None:
    """Record a student's demos from its teacher's policy (``demos_record``); an error line, or None."""
    assert run.record is not None and run.teacher is not None
    target = Path(run.settings["dataset"])
    if target.exists():
        return None
    episodes, which = run.record
    source = RunDir(run.teacher.out)
    policy: Path = source.path
    if which == "latest" and not source.has_checkpoint() and source.exported_policy.exists():
        policy = source.exported_policy  # a teacher restored from a results tree: its latest policy, exported
    cmd = [sys.executable, "-m", "herkit", "demos", "record", str(policy), "--episodes", str(episodes),
           "--checkpoint", which, "-o", str(target)]  # fmt: skip
    done = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, env={**os.environ})
    return None if done.returncode == 0 else f"recording {episodes} demos from {run.teacher.name} failed"


def _start(run: SweepRun, cores: int) -> None:
    """Start the run's ``herkit train`` with ``cores`` cores to itself: it chooses its threads and
    rollout processes within them as it would on a machine of that size (CORES_VARIABLE)."""
    run.out.mkdir(parents=True, exist_ok=True)
    (run.out / RUN_INFO).write_text(json.dumps({"variant": run.variant, "env_id": run.env_id, "seed": run.seed}))
    log = open(run.out / "sweep.log", "a")  # noqa: SIM115 (closed when the run ends)
    if run.record is not None:  # recorded here, before the student starts (a minute or so)
        failure = _record_demos(run, log)
        if failure:
            log.close()
            run.state, run.message, run.ended = "failed", failure, time.time()
            return
    # Own session: a terminal's Ctrl-C reaches the sweep only, which forwards it once (a second
    # SIGINT would make the run stop without finishing its cycle).
    env = {**os.environ, CORES_VARIABLE: str(cores)}
    run.process = subprocess.Popen(_command(run), stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=env)
    run.process.log = log
    run.state, run.started = "running", time.time()


def _finish(run: SweepRun, code: int) -> None:
    run.process.log.close()
    run.ended = time.time()
    if code == 0 or (code in STOPPED_BY_SIGNAL and run.finished()):  # stopped right after its last epoch
        run.state = "done"
    elif code in STOPPED_BY_SIGNAL:
        # Stopped from outside (a `kill` of the training, a machine going down), not a fault: herkit
        # train checkpoints on the way out (a process killed before it could has its last checkpoint,
        # if any); the sweep run again resumes it.
        run.state = "interrupted"
        run.message = f"stopped by a signal at epoch {run.epochs_done()}/{run.target}; run the sweep again to resume"
    else:
        run.state = "failed"
        try:
            tail = (run.out / "sweep.log").read_text().strip().splitlines()
            run.message = next((line for line in reversed(tail) if "error" in line.lower()), tail[-1] if tail else "")
        except OSError:
            run.message = ""
        run.message = run.message or f"exit status {code}"


def status_line(sweep: Sweep) -> str:
    counts = {s: sum(r.state == s for r in sweep.runs) for s in ("done", "running", "queued", *NOT_DONE)}
    running = " | ".join(
        f"{r.name}: epoch {r.epochs_done()}/{r.target} ({r.last_success()})" for r in sweep.runs if r.state == "running"
    )
    head = f"sweep: {counts['done']} done, {counts['running']} running, {counts['queued']} queued"
    if any(counts[s] for s in NOT_DONE):
        head += f", {counts['failed']} failed, {counts['skipped']} skipped"
        head += f", {counts['interrupted']} interrupted" if counts["interrupted"] else ""
    return head + (f" | {running}" if running else "")


def run(sweep: Sweep, poll_s: float = 1.0) -> int:
    """Run every queued run, at most ``jobs`` at a time; returns the number of runs not done (failed,
    skipped, or interrupted by a signal)."""
    for r in sweep.runs:
        if r.finished():
            r.state, r.message = "done", "finished earlier"
    done_before = sum(r.state == "done" for r in sweep.runs)
    if done_before:
        sweep.log(f"skipping {done_before} finished run(s)")
    cores = max(1, available_cores() // max(1, sweep.jobs))  # never oversubscribe the machine
    try:
        _schedule(sweep, cores, poll_s)
    except KeyboardInterrupt:
        _stop_running(sweep)
        _write_summary(sweep)
        raise
    _write_summary(sweep)
    return sum(r.state in NOT_DONE for r in sweep.runs)


def _stop_running(sweep: Sweep, grace_s: float = 600.0) -> None:
    """Ctrl-C / SIGTERM: each running run checkpoints at its next cycle boundary and stops."""
    running = [r for r in sweep.runs if r.state == "running"]
    for r in running:
        if r.process.poll() is None:
            r.process.send_signal(signal.SIGINT)
    if running:
        sweep.log(f"sweep interrupted: stopping {len(running)} running run(s) at their next cycle boundary ...")
    deadline = time.time() + grace_s
    for r in running:
        try:
            r.process.wait(timeout=max(0.0, deadline - time.time()))
        except (subprocess.TimeoutExpired, KeyboardInterrupt):  # a second Ctrl-C: stop at once
            r.process.kill()
            r.process.wait()
        if r.process.returncode == 0 and r.finished():  # it finished just then
            _finish(r, 0)
            sweep.log(f"{r.name}: done")
            continue
        r.process.log.close()
        r.state, r.ended, r.message = "interrupted", time.time(), "checkpointed; run the sweep again to resume"
        sweep.log(f"{r.name}: interrupted at epoch {r.epochs_done()}/{r.target}")


def _schedule(sweep: Sweep, cores: int, poll_s: float) -> None:
    last = ""
    while any(r.state in ("queued", "running") for r in sweep.runs):
        for r in sweep.runs:
            if r.state == "running" and r.process.poll() is not None:
                _finish(r, r.process.returncode)
                sweep.log(f"{r.name}: {r.state}{': ' + r.message if r.message else ''}")
            if r.state == "queued" and r.teacher is not None and r.teacher.state in NOT_DONE:
                r.state, r.message = "skipped", f"its demonstrator {r.teacher.name} {r.teacher.state}"
                sweep.log(f"{r.name}: skipped ({r.message})")
            elif r.state == "queued" and r.teacher is not None and r.teacher.state == "done":
                if r.record is None and not RunDir(r.teacher.out).demos.exists():
                    r.state = "skipped"
                    r.message = f"its demonstrator {r.teacher.name} recorded no successful test episodes"
                    sweep.log(f"{r.name}: skipped ({r.message})")
        for r in sweep.runs:
            if sum(x.state == "running" for x in sweep.runs) >= sweep.jobs:
                break
            if r.state == "queued" and sweep.ready(r):
                _start(r, cores)
                what = r.message if r.state == "failed" else ("resumed" if r.resumed else "started")
                sweep.log(f"{r.name}: {what}")
        line = status_line(sweep)
        if line != last:
            sweep.log(line)
            last = line
        time.sleep(poll_s)


def merge_summary(path: Path, runs: dict[str, Any], spec: str | None) -> None:
    """Write ``runs`` into the sweep summary at ``path``: their entries replace those of the same name,
    the entries of other runs (other seeds with ``--seeds``, another spec with the same ``out``, seed 1
    in a results tree that a seed-2 sweep is collected into) stay as they were."""
    try:
        earlier = json.loads(path.read_text())["runs"] if path.is_file() else {}
    except (OSError, ValueError, KeyError, TypeError):
        earlier = {}  # unreadable: rewritten from these runs alone
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"spec": spec, "runs": {**earlier, **runs}}, indent=1) + "\n")


def _write_summary(sweep: Sweep) -> None:
    """sweep.json: the state of every run of this sweep directory (see merge_summary)."""
    summary = {
        r.name: {
            "spec": str(sweep.spec_path),
            "env_id": r.env_id,
            "variant": r.variant,
            "seed": r.seed,
            "out": str(r.out),
            "state": r.state,
            "message": r.message,
            "started": r.started,
            "ended": r.ended,
            "resumed": r.resumed,
            "teacher": r.teacher.name if r.teacher else None,
        }
        for r in sweep.runs
    }
    merge_summary(sweep.out / "sweep.json", summary, str(sweep.spec_path))
