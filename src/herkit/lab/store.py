"""Keep a sweep's finished runs in git, and bring them back on a fresh machine.

    python scripts/results_store.py collect runs/sweeps/paper docs/results/paper [--demos] [--run KEY ...]
    python scripts/results_store.py restore docs/results/paper runs/sweeps/paper

``collect`` copies each run's small files (progress.csv, config.json, sweep_run.json, the summary of
its demo sets) into the results tree and exports its latest policy as policy.pt (``herkit export``:
actor, normaliser and env spec, a few hundred KB); with ``--demos`` a teacher's recorded demo set
goes too, as demos.tar.xz (a PickAndPlace teacher's 709 episodes: 22 MB of HDF5, 3.4 MB packed).
``--run ENV/VARIANT/sSEED`` collects only those runs (the one that just finished), leaving the rest of
the results tree as it is. The sweep's status file, sweep.json, is merged run by run into the results
tree's: a sweep started for seed 2 alone knows nothing of seed 1, and must not erase its entries. An
entry a sweep left as not done becomes done when the collected run has all its epochs (a run stopped
in a sweep and finished with ``herkit train --resume`` outside it).

``restore`` recreates the finished runs of a results tree as run directories (progress.csv,
config.json, sweep_run.json, the unpacked demos, policy.pt), so that ``herkit sweep`` on a new machine
counts them as done, their students find their teachers' demos, and a ``demos_record`` student can
record from its teacher's final policy (the sweep takes policy.pt where the checkpoint is missing).
Runs that did not reach their target epochs (nor their ``stop_at_success``) are left out: their
checkpoints (with the replay buffer) are not in git, and the sweep starts them again. A run directory
that exists already is never touched.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

from herkit.lab.results import epochs_of, finished_since
from herkit.lab.sweep import merge_summary
from herkit.runtime.rundir import EXPORTED_POLICY as POLICY  # the name the sweep looks for in a restored run

SMALL_FILES = ("progress.csv", "config.json", "sweep_run.json")
DEMOS_ARCHIVE = "demos.tar.xz"


def run_dirs(root: Path) -> list[Path]:
    """Every directory under ``root`` that holds a progress.csv, sorted."""
    return sorted(p.parent for p in root.rglob("progress.csv"))


def collect(sweep: Path, results: Path, demos: bool, keys: list[str] | None = None) -> None:
    herkit = [sys.executable, "-m", "herkit"]
    runs = {run.relative_to(sweep).as_posix(): run for run in run_dirs(sweep)}
    if keys is not None:
        missing = sorted(set(keys) - set(runs))
        if missing:
            raise SystemExit(f"error: no run {', '.join(missing)} under {sweep} (keys are ENV/VARIANT/sSEED)")
        runs = {key: runs[key] for key in keys}
    for run in runs.values():
        dest = results / run.relative_to(sweep)
        dest.mkdir(parents=True, exist_ok=True)
        for name in SMALL_FILES:
            if (run / name).is_file():
                shutil.copy2(run / name, dest / name)
        for meta in run.glob("demos*/metadata.json"):
            shutil.copy2(meta, dest / f"{meta.parent.name}-metadata.json")
        if demos and (run / "demos").is_dir():
            with tarfile.open(dest / DEMOS_ARCHIVE, "w:xz") as tar:
                tar.add(run / "demos", arcname="demos")
        if (run / "checkpoints" / "latest.pt").is_file():
            cmd = [*herkit, "export", str(run), "--checkpoint", "latest", "-o", str(dest / POLICY)]
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        print(f"{run} -> {dest} ({epochs_of(run)[0]} epochs)")
    if (sweep / "sweep.json").is_file():  # its entries of these runs, into the results tree's summary
        ours = json.loads((sweep / "sweep.json").read_text())
        taken = {key: entry for key, entry in ours["runs"].items() if keys is None or key in keys}
        merge_summary(results / "sweep.json", taken, ours.get("spec"))
    mark_finished(results / "sweep.json", {key: results / key for key in runs})


def mark_finished(summary: Path, runs: dict[str, Path]) -> None:
    """Entries of ``runs`` that a sweep left as not done (interrupted, then resumed with ``herkit train
    --resume`` outside it) become done where the collected run has all its epochs."""
    if not summary.is_file():
        return
    status = json.loads(summary.read_text())
    stale = {
        key: {**entry, "state": "done", "message": f"finished outside the sweep ({epochs_of(runs[key])[0]} epochs)"}
        for key, entry in status["runs"].items()
        if key in runs and entry.get("state") != "done" and finished_since(runs[key])
    }
    if stale:
        merge_summary(summary, stale, status.get("spec"))


def restore(results: Path, sweep: Path) -> None:
    for kept in run_dirs(results):
        run = sweep / kept.relative_to(results)
        done, target = epochs_of(kept)
        if not finished_since(kept):
            print(f"skip {run}: {done} of {target or '?'} epochs (the sweep runs it again)")
            continue
        if run.exists():
            print(f"skip {run}: exists")
            continue
        run.mkdir(parents=True)
        for name in (*SMALL_FILES, POLICY):
            if (kept / name).is_file():
                shutil.copy2(kept / name, run / name)
        if (kept / DEMOS_ARCHIVE).is_file():
            with tarfile.open(kept / DEMOS_ARCHIVE) as tar:
                tar.extractall(run, filter="data")
        print(f"restored {run} ({done} epochs{', demos' if (run / 'demos').is_dir() else ''})")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    c = sub.add_parser("collect", help="copy a sweep's small files and policies into a results tree")
    c.add_argument("sweep", type=Path)
    c.add_argument("results", type=Path)
    c.add_argument("--demos", action="store_true", help="also pack each teacher's demo set (demos.tar.xz)")
    c.add_argument("--run", action="append", metavar="KEY", help="only this run, ENV/VARIANT/sSEED (repeatable)")
    r = sub.add_parser("restore", help="recreate a results tree's finished runs as run directories")
    r.add_argument("results", type=Path)
    r.add_argument("sweep", type=Path)
    args = parser.parse_args(argv)
    if args.command == "collect":
        collect(args.sweep, args.results, args.demos, args.run)
    else:
        restore(args.results, args.sweep)
    return 0


if __name__ == "__main__":
    sys.exit(main())
