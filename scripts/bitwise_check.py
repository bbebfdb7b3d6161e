"""Does a change alter any number? Train the same small runs with a reference commit and with this
tree, and compare them bit for bit: every progress.csv value but the timings, and every tensor, array
and random-stream state of each checkpoint (latest.pt, best.pt, the replay buffer snapshot).

    .venv/bin/python scripts/bitwise_check.py                 # against HEAD (uncommitted changes vs HEAD)
    .venv/bin/python scripts/bitwise_check.py --ref 1a2b3c4   # against any commit
    .venv/bin/python scripts/bitwise_check.py --scenarios reach-td3 reach-ddpg   # only these

Scenarios: FetchReach TD3, DDPG, SAC and TQC (fixed seed; TQC with bf16 hidden layers), a 2-epoch
TD3 run with demos recorded by a teacher run, and a --processes 2 run. The reference runs from a
temporary git worktree of REF, this tree from a copy of its src/, both imported through PYTHONPATH
with this venv's Python. The configs themselves are not compared (a refactor may rename settings), the numbers are.
Prints one line per scenario and exits 1 on any difference. Refactors that promise to change
no numbers are checked with it.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from herkit.lab.bitwise import compare, progress

ROOT = Path(__file__).resolve().parents[1]
SMALL = [
    "--env", "FetchReach-v4", "--cycles", "3", "--batches-per-cycle", "10", "--test-rollouts", "3",
    "--hidden-size", "64", "--buffer-size", "20000", "--device", "cpu", "--seed", "3",
]  # fmt: skip
SCENARIOS: dict[str, list[str]] = {
    "reach-td3": [*SMALL, "--algo", "td3", "--epochs", "3", "--threads", "2"],
    "reach-ddpg": [*SMALL, "--algo", "ddpg", "--epochs", "3", "--threads", "2"],
    "reach-sac": [*SMALL, "--algo", "sac", "--epochs", "2", "--threads", "2"],
    "reach-tqc": [*SMALL, "--algo", "tqc", "--epochs", "2", "--threads", "2", "--precision", "bf16-hidden"],
    "teacher": [
        *SMALL,
        "--algo",
        "td3",
        "--epochs",
        "3",
        "--threads",
        "2",
        "--record-demos",
        "--workers",
        "2",
        "--cycles",
        "10",
        "--batches-per-cycle",
        "40",
    ],
    "demos": [*SMALL, "--algo", "td3", "--epochs", "2", "--threads", "2", "--workers", "2", "--demo-batch", "32"],
    "processes-2": [*SMALL, "--algo", "td3", "--epochs", "2", "--workers", "2", "--processes", "2"],
}


def run_all(src: Path, out: Path, names: list[str]) -> None:
    env = {**os.environ, "PYTHONPATH": str(src), "PYTHONHASHSEED": "0"}
    where = subprocess.run([sys.executable, "-c", "import herkit; print(herkit.__file__)"], env=env, cwd=out,
                           capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    if not Path(where).is_relative_to(src):
        raise SystemExit(f"PYTHONPATH={src} imports herkit from {where}; cannot compare")
    for name in names:
        argv = SCENARIOS[name]
        extra = ["--demos", str(out / "teacher" / "demos")] if name == "demos" else []
        cmd = [sys.executable, "-m", "herkit", "train", *argv, *extra, "--out", str(out / name)]
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=out)
        if proc.returncode != 0:
            raise SystemExit(f"{name} failed under {src}:\n{proc.stderr[-2000:]}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ref", default="HEAD", help="the commit to compare against (default HEAD)")
    parser.add_argument("--scenarios", nargs="+", choices=list(SCENARIOS), default=list(SCENARIOS),
                        help="only these (default all; 'demos' needs 'teacher')")  # fmt: skip
    args = parser.parse_args()
    names = [n for n in SCENARIOS if n in args.scenarios or (n == "teacher" and "demos" in args.scenarios)]
    with tempfile.TemporaryDirectory(prefix="herkit-bitwise-") as tmp:
        tmp_path = Path(tmp)
        worktree = tmp_path / "ref-tree"
        subprocess.run(["git", "worktree", "add", "--detach", str(worktree), args.ref], cwd=ROOT, check=True,
                       capture_output=True)  # fmt: skip
        try:
            snapshot = tmp_path / "new-src"  # a copy: edits made while this runs do not leak in
            shutil.copytree(ROOT / "src", snapshot, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
            for label, src in (("ref", worktree / "src"), ("new", snapshot)):
                (tmp_path / label).mkdir()
                run_all(src, tmp_path / label, names)
            bad = 0
            for name in names:
                problems = compare(tmp_path / "ref" / name, tmp_path / "new" / name)
                status = "bitwise equal" if not problems else f"DIFFERENT: {', '.join(problems[:8])}"
                print(f"{name:<12} {len(progress(tmp_path / 'new' / name))} epochs  {status}", flush=True)
                bad += bool(problems)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(worktree)], cwd=ROOT, capture_output=True)
    print("all scenarios bitwise equal" if not bad else f"{bad} scenario(s) differ")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
