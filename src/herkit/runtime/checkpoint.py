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

import hashlib
import io
import json
import os
import pickle
import re
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from herkit.core import faults
from herkit.core.errors import HerkitError
from herkit.core.files import atomic_write, atomic_write_text, fsync_dir, sha256_file

FORMAT_VERSION = 1
MANIFEST = "manifest.json"
MANIFEST_PREV = "manifest.prev.json"
PENDING = ".pending"  # the manifest key of a file written under its temp name, not yet renamed


class CheckpointError(HerkitError, RuntimeError):
    """A checkpoint cannot be used (missing, corrupt, unsafe, or from an incompatible version)."""


def _read_manifest(directory: Path) -> dict[str, dict[str, Any]]:
    """The manifest's entries; {} if there is none. A manifest that does not match its own checksum
    (or does not parse) is replaced by the one before it, manifest.prev.json, with a warning: its
    entries lack the newest files, so they count as unverified and the previous state is used."""
    if not (directory / MANIFEST).exists() and not (directory / MANIFEST_PREV).exists():
        return {}  # no manifest at all: a directory herkit did not write (files load as they are)
    for i, name in enumerate((MANIFEST, MANIFEST_PREV)):
        path = directory / name
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError):
            data = None
        if isinstance(data, dict) and "entries" not in data:  # written before manifests had a checksum
            return data
        if isinstance(data, dict) and data.get("sha256") == _digest(data.get("entries")):
            if i > 0:
                warn_once(f"{directory / MANIFEST} is corrupt (it does not match its checksum); using {name}")
            return dict(data["entries"])
    warn_once(f"{directory / MANIFEST} and its previous version are corrupt; no checkpoint can be verified")
    return {"__corrupt__": {}}


def _valid(path: Path) -> bool:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and ("entries" not in data or data.get("sha256") == _digest(data["entries"]))


def _digest(entries: Any) -> str:
    return hashlib.sha256(json.dumps(entries, sort_keys=True).encode()).hexdigest()


def _write_manifest(directory: Path, manifest: dict[str, dict[str, Any]]) -> None:
    current = directory / MANIFEST
    if current.exists() and _valid(current):  # a copy first: a kill between the two writes leaves both readable
        previous = current.read_bytes()
        atomic_write(directory / MANIFEST_PREV, lambda f: f.write(previous))
    text = json.dumps({"entries": manifest, "sha256": _digest(manifest)}, indent=1, sort_keys=True)
    atomic_write_text(current, text)


def _record(directory: Path, name: str, digest: str, rotated_from: str | None = None, **extra: Any) -> None:
    manifest = _read_manifest(directory)
    manifest.pop("__corrupt__", None)
    if rotated_from is not None and rotated_from in manifest:
        manifest[_prev_name(rotated_from)] = manifest[rotated_from]
    manifest.pop(name + PENDING, None)
    manifest[name] = {"sha256": digest, "size": (directory / name).stat().st_size, **extra}
    _write_manifest(directory, manifest)


def _record_pending(directory: Path, name: str, digest: str) -> None:
    """Before a file gets its real name: its digest, so that a kill between the renames and the final
    record still leaves it verifiable (a file is good if its digest is any the manifest recorded)."""
    manifest = _read_manifest(directory)
    manifest.pop("__corrupt__", None)
    manifest[name + PENDING] = {"sha256": digest}
    _write_manifest(directory, manifest)


def _managed(manifest: dict[str, dict[str, Any]], name: str) -> bool:
    """Whether the manifest vouches for files of this name: it recorded the name (or it pending, or, for a
    NAME.prev.pt, the NAME.pt it was rotated from). Other files (an export written beside the
    checkpoints, a directory herkit did not write) load as they are."""
    if "__corrupt__" in manifest:
        return True
    rotated_from = name.replace(".prev.", ".", 1) if ".prev." in name else None
    return any(n in manifest for n in (name, name + PENDING, rotated_from) if n)


def _known_digests(manifest: dict[str, dict[str, Any]]) -> set[str]:
    return {entry["sha256"] for entry in manifest.values() if isinstance(entry, dict) and "sha256" in entry}


def _prev_name(name: str) -> str:
    stem, dot, ext = name.rpartition(".")
    return f"{stem}.prev.{ext}" if dot else f"{name}.prev"


_warned: set[str] = set()


def warn_once(text: str) -> None:
    """A warning printed once per process, however many times the same file is read."""
    if text not in _warned:
        _warned.add(text)
        warnings.warn(text, stacklevel=3)


def save(path: Path, state: dict[str, Any]) -> None:
    """Save a weights_only-loadable state dict at ``path``, keeping the previous one as .prev.

    The state is serialised in memory first, so that a full disk surfaces as the OSError of a plain
    write (ENOSPC), not as an error from inside torch's zip writer."""
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {"format_version": FORMAT_VERSION, **state}
    buf = io.BytesIO()
    torch.save(state, buf)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(buf.getbuffer())
            f.flush()
            os.fsync(f.fileno())
        digest = sha256_file(tmp)
        _record_pending(path.parent, path.name, digest)
        faults.point("checkpoint.tmp")
        rotated = path.exists()
        if rotated:
            os.replace(path, path.with_name(_prev_name(path.name)))
            faults.point("checkpoint.rotated")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)
    faults.point("checkpoint.replaced")
    _record(
        path.parent,
        path.name,
        digest,
        rotated_from=path.name if rotated else None,
        epoch=state.get("progress", {}).get("epoch"),
    )


def recorded_epoch(path: Path) -> int | None:
    """The epoch of the state in checkpoint ``path`` (as its manifest recorded it; read from the file if
    the manifest does not say), or None without a usable file."""
    entry = _read_manifest(path.parent).get(path.name, {})
    if isinstance(entry, dict) and entry.get("epoch") is not None:
        return int(entry["epoch"])
    if not path.is_file():
        return None
    try:
        return int(_torch_load(path).get("progress", {}).get("epoch"))
    except (CheckpointError, TypeError, ValueError):
        return None


def save_arrays(path: Path, arrays: dict[str, np.ndarray]) -> str:
    """Save arrays as an uncompressed .npz (no pickle), atomically; record and return its sha256."""
    path.parent.mkdir(parents=True, exist_ok=True)
    digest = atomic_write(path, lambda f: np.savez(f, **arrays), fault="buffer.tmp")  # type: ignore[arg-type]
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
    known = _known_digests(manifest)
    candidates = [path, path.with_name(_prev_name(path.name))]
    problems: list[str] = []
    for i, candidate in enumerate(candidates):
        if not candidate.is_file():
            if i == 0:
                problems.append(f"{candidate.name} is missing")
            continue
        if _managed(manifest, candidate.name) and sha256_file(candidate) not in known:
            what = "cannot be verified (its manifest is corrupt)" if "__corrupt__" in manifest else (
                "does not match its recorded checksum (cut-off write or corruption)")  # fmt: skip
            problems.append(f"{candidate.name} {what}")
            continue
        try:
            state = _torch_load(candidate)
        except CheckpointError as exc:
            if "refusing" in str(exc) or "format" in str(exc):
                raise
            problems.append(str(exc))
            continue
        if i > 0:
            warn_once(f"{'; '.join(problems)}; using the previous checkpoint {candidate}")
        return state
    raise CheckpointError(f"no usable checkpoint at {path}: {'; '.join(problems)}")
