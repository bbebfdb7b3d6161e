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
import csv
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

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
TIMING = ("wall_s", "epoch_s", "time/")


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


def progress(run: Path) -> list[dict[str, str]]:
    with open(run / "progress.csv") as f:
        return [{k: v for k, v in r.items() if not k.startswith(TIMING)} for r in csv.DictReader(f)]


def differences(a: Any, b: Any, where: str = "") -> list[str]:
    """Paths at which two nested checkpoint structures differ (tensors and arrays bit for bit)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if set(a) != set(b):
            return [f"{where}: keys {sorted(set(a) ^ set(b))}"]
        return [d for k in a for d in differences(a[k], b[k], f"{where}/{k}")]
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if len(a) != len(b):
            return [f"{where}: length {len(a)} != {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in differences(x, y, f"{where}[{i}]")]
    if isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor):
        return [] if a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b) else [where]
    if isinstance(a, np.ndarray) and isinstance(b, np.ndarray):
        return [] if a.dtype == b.dtype and np.array_equal(a, b) else [where]
    return [] if a == b else [f"{where}: {a!r} != {b!r}"]


def checkpoint_state(path: Path) -> dict[str, Any]:
    state = torch.load(path, map_location="cpu", weights_only=True)
    # Wall-clock time and where the run was written legitimately differ.
    state["progress"]["wall_s"] = 0.0
    state["progress"]["rows"] = [
        {k: v for k, v in r.items() if not k.startswith(TIMING)} for r in state["progress"]["rows"]
    ]
    # The config's layout may change (that is what refactors do); the numbers it produced may not.
    del state["config"]
    # The buffer snapshot's checksum follows its file layout; its episodes are compared on their own.
    state["buffer"].pop("sha256", None)
    # Env spec fields added later with their default value are not a difference.
    import dataclasses

    from herkit.core.spec import EnvSpec

    defaults = {f.name: f.default if f.default is not dataclasses.MISSING else f.default_factory()
                for f in dataclasses.fields(EnvSpec) if f.default is not dataclasses.MISSING
                or f.default_factory is not dataclasses.MISSING}  # fmt: skip
    spec = state["policy"]["spec"]
    for key, value in defaults.items():
        same = list(spec.get(key, ())) == list(value) if isinstance(value, tuple) else spec.get(key) == value
        if key in spec and same:
            del spec[key]
    return state


def compare(ref: Path, new: Path) -> list[str]:
    problems = []
    if progress(ref) != progress(new):
        problems.append("progress.csv")
    for ckpt in sorted((ref / "checkpoints").rglob("*.pt")):
        other = new / ckpt.relative_to(ref)
        if not other.exists():
            problems.append(f"{other.name} missing")
            continue
        problems += [
            f"{ckpt.relative_to(ref)}{d}" for d in differences(checkpoint_state(ckpt), checkpoint_state(other))
        ]
    for npz in sorted((ref / "checkpoints").rglob("buffer-*.npz")):
        other = new / npz.relative_to(ref)
        if not other.exists():
            problems.append(f"{other.name} missing")
            continue
        problems += [f"{npz.name}/{k}" for k in buffer_differences(npz, other, ref)]
    return problems


def buffer_differences(a: Path, b: Path, run: Path) -> list[str]:
    """Compare two replay snapshots by their episodes (each read by this tree's buffer, so a change
    of the snapshot's layout is not a difference): every live episode's rows, length, terminal flag."""
    import json

    from herkit.core.spec import EnvSpec
    from herkit.data.replay import ReplayBuffer

    meta = json.loads((run / "config.json").read_text())
    spec = EnvSpec(**{k: v for k, v in meta["env_spec"].items() if k in EnvSpec.__dataclass_fields__})
    train = meta["config"]["train"]
    size = int(train["buffer_size"]) * (int(train["workers"]) // int(train.get("processes", 1)))
    views = []
    for path in (a, b):
        buf = ReplayBuffer(spec, size)
        with np.load(path) as arrays:
            buf.load_state_arrays({k: arrays[k] for k in arrays.files})
        views.append(buf.episodes())
    va, vb = views
    if not (np.array_equal(va.lengths, vb.lengths) and np.array_equal(va.terminated, vb.terminated)):
        return ["episodes"]
    bad = []
    for key in ("obs", "achieved_goal", "desired_goal", "action"):
        rows_a = np.concatenate([getattr(va, key)[s : s + n + 1] for s, n in zip(va.starts, va.lengths)])
        rows_b = np.concatenate([getattr(vb, key)[s : s + n + 1] for s, n in zip(vb.starts, vb.lengths)])
        if key in ("desired_goal", "action"):  # T_i rows of each episode; the row after is unused
            keep = np.concatenate([np.arange(n + 1) < n for n in va.lengths])
            rows_a, rows_b = rows_a[keep], rows_b[keep]
        if not np.array_equal(rows_a, rows_b):
            bad.append(key)
    return bad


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
