"""Demonstration sets: recording, the Minari format, the Baselines .npz import, checks.

A demo set is a batch of whole episodes in the time-index convention of
:mod:`herkit.data.her`, plus per-episode success and the epoch it was recorded in.
On disk it is a Minari dataset (Farama's offline-RL format, HDF5 underneath):
observations as the env's Dict space with T + 1 rows per episode, actions,
rewards, and ``infos["is_success"]``; herkit's own facts (env id, source run
and checkpoint, algorithm, epochs, herkit version) are in the dataset metadata
under keys starting with ``herkit_``. Loading needs no pickle.

OpenAI Baselines' demo scripts wrote ``.npz`` files of Python objects (lists of
observation dicts); reading those needs pickle, which can run code hidden in
the file, so it is refused unless the user passes ``allow_pickle=True``.
"""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from herkit.core import faults
from herkit.core.errors import HerkitError
from herkit.core.files import sha256_file
from herkit.core.spec import EnvSpec, RewardFn, success_key, success_of
from herkit.data.episodes import EPISODE_KEYS, EpisodeBatch, episode_shapes
from herkit.data.replay import ReplayBuffer

FORMAT = "herkit-demos/1"
CHECKSUMS = "herkit-checksums.json"  # sha256 of every file of a demo set herkit wrote


class DemoError(HerkitError, ValueError):
    """A demo set is missing, unreadable, empty, non-finite or for another env (user-facing)."""


@dataclass(frozen=True)
class DemoSet:
    """Whole episodes, padded to the time limit T, with ``lengths`` and ``terminated`` among the episode arrays."""

    env_id: str
    episodes: dict[str, np.ndarray]
    rewards: np.ndarray  # (n, T) env rewards of the stored transitions (the first lengths[i] of each row)
    success: np.ndarray  # (n,) is_success at the last step
    epochs: np.ndarray  # (n,) epoch of the run each episode came from; -1 if not from a training run
    metadata: dict[str, Any] = field(default_factory=dict)
    env_kwargs: dict[str, Any] | None = None  # the gym.make kwargs it was recorded with; None: not known

    @property
    def n_episodes(self) -> int:
        return int(self.episodes["action"].shape[0])

    @property
    def horizon(self) -> int:
        return int(self.episodes["action"].shape[1])

    @property
    def lengths(self) -> np.ndarray:
        return self.episodes["lengths"]

    @property
    def n_transitions(self) -> int:
        return int(self.lengths.sum())

    def summary(self) -> str:
        epochs = self.epochs[self.epochs >= 0]
        epoch_text = f"epochs {int(epochs.min())}-{int(epochs.max())}" if epochs.size else "epochs: n/a"
        source = self.metadata.get("source_run") or self.metadata.get("source") or "unknown"
        ckpt = self.metadata.get("source_checkpoint")
        return (
            f"env {self.env_id} | {self.n_episodes} episodes | {self.n_transitions} transitions | "
            f"success {float(self.success.mean()) if self.n_episodes else float('nan'):.3f} | "
            f"source {source}{f' ({ckpt})' if ckpt else ''} | algo {self.metadata.get('algo', '?')} | {epoch_text}"
        )


def empty(spec: EnvSpec, metadata: dict[str, Any] | None = None) -> DemoSet:
    shapes = episode_shapes(spec)
    return DemoSet(
        env_id=spec.env_id,
        episodes=_with_lengths({k: np.zeros((0, *shapes[k]), np.float32) for k in EPISODE_KEYS}),
        rewards=np.zeros((0, spec.horizon), np.float32),
        success=np.zeros(0, bool),
        epochs=np.zeros(0, np.int64),
        metadata=dict(metadata or {}),
    )


def _with_lengths(episodes: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Episode arrays with ``lengths`` and ``terminated`` (full length, not terminated, where missing)."""
    n, horizon = episodes["action"].shape[:2]
    return {
        **episodes,
        "lengths": np.asarray(episodes.get("lengths", np.full(n, horizon)), np.int64),
        "terminated": np.asarray(episodes.get("terminated", np.zeros(n, bool)), bool),
    }


def successful(batch: EpisodeBatch, env_id: str, reward_fn: RewardFn, epoch: int = -1) -> DemoSet:
    """The successful episodes of a batch (success = is_success at each episode's last step)."""
    keep = batch.success > 0.5
    episodes = _with_lengths({k: v[keep] for k, v in batch.episodes.items()})
    rewards = np.asarray(
        reward_fn(episodes["achieved_goal"][:, 1:], episodes["desired_goal"], None), np.float32
    ).reshape(episodes["action"].shape[:2])
    n = int(keep.sum())
    return DemoSet(env_id, episodes, rewards, np.ones(n, bool), np.full(n, epoch, np.int64))


def concat(a: DemoSet, b: DemoSet) -> DemoSet:
    if a.env_id != b.env_id:
        raise DemoError(f"cannot join demos of {a.env_id} and {b.env_id}")
    return replace(
        a,
        episodes={k: np.concatenate([a.episodes[k], b.episodes[k]]) for k in (*EPISODE_KEYS, "lengths", "terminated")},
        rewards=np.concatenate([a.rewards, b.rewards]),
        success=np.concatenate([a.success, b.success]),
        epochs=np.concatenate([a.epochs, b.epochs]),
    )


def select(demos: DemoSet, mask: np.ndarray) -> DemoSet:
    return replace(
        demos,
        episodes={k: v[mask] for k, v in demos.episodes.items()},
        rewards=demos.rewards[mask],
        success=demos.success[mask],
        epochs=demos.epochs[mask],
    )


def fit_horizon(demos: DemoSet, horizon: int) -> DemoSet:
    """Pad a demo set's episodes to an env's time limit (a dataset whose episodes all ended early
    does not know it), repeating each episode's last rows; longer episodes are an error."""
    if demos.horizon == horizon or demos.n_episodes == 0:
        return demos
    if demos.horizon > horizon or int(demos.lengths.max()) > horizon:
        raise DemoError(f"demo episodes of up to {int(demos.lengths.max())} steps do not fit a time limit of {horizon}")
    extra = horizon - demos.horizon

    def pad(x: np.ndarray) -> np.ndarray:
        return np.concatenate([x, np.repeat(x[:, -1:], extra, axis=1)], axis=1)

    episodes = {k: pad(v) if k in EPISODE_KEYS else v for k, v in demos.episodes.items()}
    return replace(demos, episodes=episodes, rewards=pad(demos.rewards))


# ----------------------------------------------------------------------- checks
def check(demos: DemoSet, spec: EnvSpec | None = None, source: str = "demos") -> None:
    """Refuse empty, non-finite, or (given ``spec``) incompatible demo sets, naming what is wrong."""
    if demos.n_episodes == 0:
        raise DemoError(f"{source} holds no episodes")
    for key in (*EPISODE_KEYS, "rewards"):
        values = demos.rewards if key == "rewards" else demos.episodes[key]
        bad = ~np.isfinite(values).reshape(values.shape[0], -1).all(axis=1)
        if bad.any():
            raise DemoError(f"{source}: episode {int(np.argmax(bad))} has NaN or inf in {key}")
    if spec is None:
        return
    if demos.env_id != spec.env_id:
        raise DemoError(f"{source} were recorded on {demos.env_id}, but this run trains on {spec.env_id}")
    if demos.env_kwargs is not None and demos.env_kwargs != spec.env_kwargs:
        raise DemoError(
            f"{source} were recorded on {demos.env_id} with env kwargs {json.dumps(demos.env_kwargs)}, but this "
            f"run makes it with {json.dumps(spec.env_kwargs)}"
        )
    expected = episode_shapes(spec)
    for key in EPISODE_KEYS:
        got = demos.episodes[key].shape[1:]
        if got != expected[key]:
            raise DemoError(f"{source} have {key} of shape {got} per episode, but {spec.env_id} needs {expected[key]}")


# ---------------------------------------------------------------------- Minari
def _spaces(spec: EnvSpec) -> tuple[Any, Any]:
    import gymnasium as gym

    box = lambda n: gym.spaces.Box(-np.inf, np.inf, (n,), np.float64)  # noqa: E731
    obs_space = gym.spaces.Dict(
        {"observation": box(spec.obs_dim), "achieved_goal": box(spec.goal_dim), "desired_goal": box(spec.goal_dim)}
    )
    action_space = gym.spaces.Box(-spec.max_action, spec.max_action, (spec.action_dim,), np.float32)
    return obs_space, action_space


def save(demos: DemoSet, path: Path, spec: EnvSpec) -> Path:
    """Write a Minari dataset at ``path`` (a directory), replacing any old one atomically."""
    import minari
    from minari.data_collector.episode_buffer import EpisodeBuffer
    from minari.dataset.minari_storage import MinariStorage

    # Absolute: Minari's size bookkeeping joins a relative data path with itself.
    path = Path(path).resolve()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    obs_space, action_space = _spaces(spec)
    storage = MinariStorage.new(tmp, observation_space=obs_space, action_space=action_space, data_format="hdf5")
    ep = demos.episodes
    buffers = []
    for i in range(demos.n_episodes):
        length, ended = int(demos.lengths[i]), bool(demos.episodes["terminated"][i])
        success = np.zeros(length + 1, bool)
        success[-1] = bool(demos.success[i])
        desired = ep["desired_goal"][i, :length]
        buffers.append(
            EpisodeBuffer(
                id=i,
                observations={
                    "observation": ep["obs"][i, : length + 1],
                    "achieved_goal": ep["achieved_goal"][i, : length + 1],
                    # Gymnasium returns the goal with every observation; row T repeats the last goal.
                    "desired_goal": np.concatenate([desired, desired[-1:]]),
                },
                actions=ep["action"][i, :length],
                rewards=demos.rewards[i, :length],
                terminations=np.eye(1, length, length - 1, dtype=bool)[0] & ended,
                truncations=np.eye(1, length, length - 1, dtype=bool)[0] & (not ended),
                infos={"is_success": success},
            )
        )
    storage.update_episodes(buffers)
    # Minari's dataset ids allow letters, digits, - and _ (a MODULE:ID env id has : and .)
    env_name = re.sub(r"[^-\w]", "-", demos.env_id.split(":")[-1].split("-v")[0])
    set_name = re.sub(r"[^-\w]", "-", path.name.replace("_", "-"))
    storage.update_metadata(
        {
            "dataset_id": f"herkit/{env_name}/{set_name}-v0",
            "minari_version": minari.__version__,
            "algorithm_name": f"herkit {demos.metadata.get('algo', '?')}+HER",
            "description": "Successful deterministic episodes recorded by herkit",
            "herkit_format": FORMAT,
            "herkit_env_id": demos.env_id,
            "herkit_spec": {
                "obs_dim": spec.obs_dim,
                "goal_dim": spec.goal_dim,
                "action_dim": spec.action_dim,
                "max_action": spec.max_action,
                "horizon": spec.horizon,
                "env_kwargs": spec.env_kwargs,
            },
            "herkit_epochs": [int(e) for e in demos.epochs],
            "herkit_metadata": demos.metadata,
        }
    )
    sums = {str(p.relative_to(tmp)): sha256_file(p) for p in sorted(tmp.rglob("*")) if p.is_file()}
    (tmp / CHECKSUMS).write_text(json.dumps(sums, indent=1) + "\n")
    if path.exists():
        old = path.with_name(path.name + ".old")
        shutil.rmtree(old, ignore_errors=True)
        path.rename(old)
        tmp.rename(path)
        shutil.rmtree(old, ignore_errors=True)
    else:
        tmp.rename(path)
    return path


def _minari_data_path(source: str) -> Path:
    path = Path(source)
    if path.is_dir():
        for candidate in (path, path / "data"):
            if (candidate / "metadata.json").is_file():
                return candidate
        raise DemoError(f"{source} is a directory but not a Minari dataset (no metadata.json)")
    try:
        from minari.storage.local import get_dataset_path

        data = Path(get_dataset_path(source)) / "data"
    except Exception as exc:  # invalid id syntax and the like
        raise DemoError(f"{source!r} is neither a demo file or directory nor a Minari dataset id ({exc})") from None
    if not (data / "metadata.json").is_file():
        raise DemoError(f"no demo file or directory {source!r}, and no local Minari dataset with that id")
    return data


def _minari_success(infos: Any) -> bool:
    """A Minari episode's success: its infos' success key (herkit.core.spec.success_key) at the last step."""
    key = success_key(infos) if isinstance(infos, dict) else None
    return bool(np.asarray(infos[key])[-1]) if key else False


def verify_checksums(data_path: Path, source: str) -> None:
    """A demo set herkit wrote lists its files' sha256 (CHECKSUMS): each must still match."""
    listed = data_path / CHECKSUMS
    if not listed.is_file():
        return  # written by another tool (or by herkit before it kept checksums)
    try:
        sums = json.loads(listed.read_text())
    except ValueError:
        raise DemoError(f"demos {source}: {CHECKSUMS} is corrupt") from None
    for name, digest in sums.items():
        path = data_path / name
        if not path.is_file() or sha256_file(path) != digest:
            raise DemoError(
                f"demos {source}: {name} does not match its checksum (missing, changed or corrupted since herkit "
                "wrote it); record the demo set again or restore it"
            )


def load_minari(source: str) -> DemoSet:
    from minari import MinariDataset

    data_path = _minari_data_path(source)
    verify_checksums(data_path, source)
    try:
        meta = json.loads((data_path / "metadata.json").read_text())
        dataset = MinariDataset(data_path)
        episodes = list(dataset.iterate_episodes())
    except DemoError:
        raise
    except Exception as exc:  # h5py / json errors on truncated or corrupt files
        raise DemoError(f"cannot read demos {source}: {type(exc).__name__}: {exc}".splitlines()[0]) from None
    env_id = meta.get("herkit_env_id") or (dataset.spec.env_spec.id if dataset.spec.env_spec else None)
    if env_id is None:
        raise DemoError(f"{source}: the dataset names no env id")
    if not episodes:
        raise DemoError(f"{source} holds no episodes")
    lengths = np.asarray([len(e.actions) for e in episodes], np.int64)
    horizon = int(meta.get("herkit_spec", {}).get("horizon") or lengths.max())
    if lengths.max() > horizon or lengths.min() < 1:
        raise DemoError(
            f"{source}: episode lengths {lengths.min()}-{lengths.max()} do not fit the time limit {horizon}"
        )

    def padded(x: np.ndarray, rows: int) -> np.ndarray:  # repeat the last row up to the time limit
        x = np.asarray(x, np.float32)
        return np.concatenate([x, np.repeat(x[-1:], rows - len(x), axis=0)]) if len(x) < rows else x

    try:
        obs = np.stack([padded(e.observations["observation"], horizon + 1) for e in episodes])
        achieved = np.stack([padded(e.observations["achieved_goal"], horizon + 1) for e in episodes])
        desired = np.stack([padded(e.observations["desired_goal"][:-1], horizon) for e in episodes])
    except (KeyError, TypeError, IndexError):
        raise DemoError(
            f"{source}: observations are not goal-env dicts (observation, achieved_goal, desired_goal)"
        ) from None
    action = np.stack([padded(e.actions, horizon) for e in episodes])
    rewards = np.stack([padded(e.rewards, horizon) for e in episodes])
    terminated = np.asarray([bool(np.asarray(e.terminations)[-1]) for e in episodes])
    success = np.asarray([_minari_success(e.infos) for e in episodes])
    epochs = np.asarray(meta.get("herkit_epochs") or [-1] * len(episodes), np.int64)
    if epochs.shape[0] != len(episodes):
        raise DemoError(f"{source}: metadata lists {epochs.shape[0]} epochs for {len(episodes)} episodes")
    metadata = dict(meta.get("herkit_metadata") or {})
    metadata.setdefault("source", str(source))
    return DemoSet(
        env_id=env_id,
        episodes={
            "obs": obs,
            "achieved_goal": achieved,
            "desired_goal": desired,
            "action": action,
            "lengths": lengths,
            "terminated": terminated,
        },  # fmt: skip
        rewards=rewards,
        success=success,
        epochs=epochs,
        metadata=metadata,
        env_kwargs=meta.get("herkit_spec", {}).get("env_kwargs"),
    )


# ------------------------------------------------------------- Baselines import
def load_baselines_npz(path: Path, env_id: str, reward_fn: RewardFn, allow_pickle: bool) -> DemoSet:
    """Read a Baselines demo file (keys obs, acs, info: lists of per-episode Python objects)."""
    if not allow_pickle:
        raise DemoError(
            f"{path} is an OpenAI Baselines demo file: its observations are pickled Python objects, and "
            "unpickling can run code hidden in the file. Pass --allow-pickle only if you trust its source."
        )
    try:
        with np.load(path, allow_pickle=True) as data:
            obs_eps, act_eps = data["obs"], data["acs"]
            info_eps = data["info"] if "info" in data.files else None
    except KeyError as exc:
        raise DemoError(f"{path} is not a Baselines demo file (missing key {exc})") from None
    except Exception as exc:
        raise DemoError(f"cannot read {path}: {type(exc).__name__}: {exc}".splitlines()[0]) from None
    try:
        obs = np.asarray([[o["observation"] for o in ep] for ep in obs_eps], np.float32)
        achieved = np.asarray([[o["achieved_goal"] for o in ep] for ep in obs_eps], np.float32)
        desired = np.asarray([[o["desired_goal"] for o in ep[:-1]] for ep in obs_eps], np.float32)
        action = np.asarray([list(ep) for ep in act_eps], np.float32)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise DemoError(f"{path}: unexpected Baselines demo layout ({type(exc).__name__}: {exc})") from None
    n = action.shape[0]
    if info_eps is not None:
        try:
            success = np.asarray([bool(success_of(ep[-1])) for ep in info_eps])
        except (AttributeError, IndexError, TypeError):
            success = np.zeros(n, bool)
    else:
        success = np.zeros(n, bool)
    rewards = np.asarray(reward_fn(achieved[:, 1:], desired, None), np.float32).reshape(n, -1)
    return DemoSet(
        env_id=env_id,
        episodes=_with_lengths({"obs": obs, "achieved_goal": achieved, "desired_goal": desired, "action": action}),
        rewards=rewards,
        success=success,
        epochs=np.full(n, -1, np.int64),
        metadata={"source": str(path), "imported_from": "openai-baselines npz"},
    )


def load(
    source: str, allow_pickle: bool = False, env_id: str | None = None, reward_fn: RewardFn | None = None
) -> DemoSet:
    """Load demos from a Minari dataset directory or id, or a Baselines .npz (needs env_id, reward_fn)."""
    path = Path(source)
    if path.suffix == ".npz":
        if not path.is_file():
            raise DemoError(f"no demo file {source}")
        if env_id is None or reward_fn is None:
            raise DemoError(f"{source}: a Baselines .npz names no env; give the env id (--env)")
        demos = load_baselines_npz(path, env_id, reward_fn, allow_pickle)
    else:
        demos = load_minari(source)
    check(demos, source=str(source))
    return demos


def source_metadata(
    source_run: Path | str, source_checkpoint: str, algo: str, seed: int, **extra: Any
) -> dict[str, Any]:
    """Where a demo set came from, as its metadata records it (``herkit demos info`` shows it)."""
    from herkit import __version__

    return {
        "source_run": str(source_run),
        "source_checkpoint": source_checkpoint,
        "algo": algo,
        "herkit_version": __version__,
        "seed": seed,
        **extra,
    }


class DemoRecorder:
    """``--record-demos``: keeps every successful test episode with its epoch, and rewrites the set
    at ``path`` (a Minari dataset) after each epoch that added one."""

    def __init__(self, spec: EnvSpec, reward_fn: RewardFn, path: Path, metadata: dict[str, Any]) -> None:
        self.spec, self.reward_fn, self.path = spec, reward_fn, path
        self.recorded = empty(spec, metadata)

    @property
    def n_episodes(self) -> int:
        return self.recorded.n_episodes

    def add(self, batch: EpisodeBatch, epoch: int) -> None:
        """Keep the successful episodes of ``batch``, test episodes of ``epoch`` (numbered from 1)."""
        self.recorded = concat(self.recorded, successful(batch, self.spec.env_id, self.reward_fn, epoch=epoch))
        if self.recorded.n_episodes:
            faults.point("demos.saving")
            save(self.recorded, self.path, self.spec)

    def restore(self, epoch: int) -> None:
        """On resume: what was written up to ``epoch`` (the set is written before each epoch's checkpoint)."""
        if self.path.exists():
            saved = load_minari(str(self.path))
            self.recorded = replace(select(saved, saved.epochs <= epoch), metadata=self.recorded.metadata)


def for_training(settings: Any, spec: EnvSpec, reward_fn: RewardFn) -> tuple[DemoSet, ReplayBuffer]:
    """The demo set ``settings.dataset`` names (a DemoConfig), checked against the env and padded to its
    time limit, and a replay buffer that holds exactly its episodes (the learner's demo rows come from it)."""
    loaded = load(settings.dataset, settings.allow_pickle, spec.env_id, reward_fn)
    demo_set = fit_horizon(loaded, spec.horizon)
    check(demo_set, spec, source=f"demos {settings.dataset}")
    lengths = demo_set.lengths
    buffer = ReplayBuffer(spec, int(lengths.sum()), rows=int((lengths + 1).sum()))
    buffer.store(demo_set.episodes, np.random.default_rng(0))
    return demo_set, buffer
