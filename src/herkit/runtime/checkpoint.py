"""Crash-safe checkpoint files.

Each file is written to a temp file, fsynced and renamed into place, so a crash
never leaves a half-written file under a real name. ``save`` keeps the previous
version as ``NAME.prev.pt``; ``checkpoints/manifest.json`` lists the sha256 of
every file written completely. ``load`` accepts a file only if its hash is in
the manifest (or, without a manifest, if it loads), and otherwise falls back to
the previous version with a warning. Files load with ``weights_only=True``: a
file crafted to run code on load is refused.
"""

from __future__ import annotations

import json
import os
import pickle
import re
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from herkit.core.errors import HerkitError
from herkit.core.files import atomic_write, atomic_write_text, fsync_dir, sha256_file

FORMAT_VERSION = 1
MANIFEST = "manifest.json"


class CheckpointError(HerkitError, RuntimeError):
    """A checkpoint cannot be used (missing, corrupt, unsafe, or from an incompatible version)."""


def _read_manifest(directory: Path) -> dict[str, dict[str, Any]]:
    try:
        data = json.loads((directory / MANIFEST).read_text())
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}


def _write_manifest(directory: Path, manifest: dict[str, dict[str, Any]]) -> None:
    atomic_write_text(directory / MANIFEST, json.dumps(manifest, indent=1, sort_keys=True))


def _record(directory: Path, name: str, digest: str, rotated_from: str | None = None, **extra: Any) -> None:
    manifest = _read_manifest(directory)
    if rotated_from is not None and rotated_from in manifest:
        manifest[_prev_name(rotated_from)] = manifest[rotated_from]
    manifest[name] = {"sha256": digest, "size": (directory / name).stat().st_size, **extra}
    _write_manifest(directory, manifest)


def _prev_name(name: str) -> str:
    stem, dot, ext = name.rpartition(".")
    return f"{stem}.prev.{ext}" if dot else f"{name}.prev"


def save(path: Path, state: dict[str, Any]) -> None:
    """Save a weights_only-loadable state dict at ``path``, keeping the previous one as .prev."""
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {"format_version": FORMAT_VERSION, **state}
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        digest = sha256_file(tmp)
        rotated = path.exists()
        if rotated:
            os.replace(path, path.with_name(_prev_name(path.name)))
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
    _record(
        path.parent,
        path.name,
        digest,
        rotated_from=path.name if rotated else None,
        epoch=state.get("progress", {}).get("epoch"),
    )


def save_arrays(path: Path, arrays: dict[str, np.ndarray]) -> str:
    """Save arrays as an uncompressed .npz (no pickle), atomically; record and return its sha256."""
    path.parent.mkdir(parents=True, exist_ok=True)
    digest = atomic_write(path, lambda f: np.savez(f, **arrays))  # type: ignore[arg-type]
    _record(path.parent, path.name, digest)
    return digest


def load_arrays(path: Path, expected_sha256: str | None = None) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise CheckpointError(f"missing file {path}")
    if expected_sha256 is not None and sha256_file(path) != expected_sha256:
        raise CheckpointError(f"{path} does not match the checksum its checkpoint recorded")
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except (ValueError, OSError, EOFError) as exc:
        raise CheckpointError(f"cannot read {path}: {exc}") from None


def _torch_load(path: Path) -> dict[str, Any]:
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        text = str(exc)
        detail = re.search(r"WeightsUnpickler error:\s*(.+)", text)
        reason = detail.group(1).strip() if detail else text.splitlines()[0] if text else ""
        if "Unsupported global" in text:
            name = re.search(r"GLOBAL (\S+)", text)
            raise CheckpointError(
                f"refusing to load {path}: it asks to call {name.group(1) if name else 'an unknown object'}, "
                "which could run code; herkit checkpoints hold only tensors and plain data"
            ) from None
        raise CheckpointError(f"{path} is not a readable checkpoint ({reason[:120]})") from None
    except Exception as exc:  # truncated zip, bad magic, ...
        raise CheckpointError(
            f"{path} is not a readable checkpoint: {type(exc).__name__}: {exc}".splitlines()[0]
        ) from None
    if not isinstance(state, dict) or "format_version" not in state:
        raise CheckpointError(f"{path} is not a herkit checkpoint (no format_version)")
    version = state["format_version"]
    if version != FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has checkpoint format {version}; this herkit ({_herkit_version()}) reads format {FORMAT_VERSION}"
            f" (written by herkit {state.get('herkit_version', '?')})"
        )
    return state


def _herkit_version() -> str:
    from herkit import __version__

    return __version__


def load(path: Path) -> dict[str, Any]:
    """Load a checkpoint, verifying it against the manifest; fall back to NAME.prev.pt if it is bad."""
    path = Path(path)
    manifest = _read_manifest(path.parent)
    candidates = [path, path.with_name(_prev_name(path.name))]
    problems: list[str] = []
    for i, candidate in enumerate(candidates):
        if not candidate.is_file():
            if i == 0:
                problems.append(f"{candidate.name} is missing")
            continue
        recorded = manifest.get(candidate.name, {}).get("sha256")  # files herkit did not write here: none
        if recorded is not None and sha256_file(candidate) != recorded:
            problems.append(f"{candidate.name} does not match its recorded checksum (cut-off write or corruption)")
            continue
        try:
            state = _torch_load(candidate)
        except CheckpointError as exc:
            if "refusing" in str(exc) or "format" in str(exc):
                raise
            problems.append(str(exc))
            continue
        if i > 0:
            warnings.warn(f"{'; '.join(problems)}; using the previous checkpoint {candidate}", stacklevel=2)
        return state
    raise CheckpointError(f"no usable checkpoint at {path}: {'; '.join(problems)}")
