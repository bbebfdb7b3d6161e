"""Two runs compared bit for bit: every progress.csv value but the timings, and every tensor, array and
random-stream state of each checkpoint (latest.pt, best.pt, the replay buffer snapshot's episodes).
``scripts/bitwise_check.py`` compares a commit's runs with this tree's; the fault matrix compares a
resumed run with an uninterrupted one."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from herkit.core.spec import EnvSpec
from herkit.data.replay import ReplayBuffer

TIMING = ("wall_s", "epoch_s", "time/", "mem/")  # what differs from run to run by its nature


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
    defaults: dict[str, Any] = {}
    for f in dataclasses.fields(EnvSpec):
        if f.default is not dataclasses.MISSING:
            defaults[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            defaults[f.name] = f.default_factory()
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
