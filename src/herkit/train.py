"""The training loop: epochs of cycles of (rollouts, normaliser update, updates).

Per cycle (Baselines' HER): every env runs one exploring episode, the episodes
go to the buffer, the normalisers are updated from HER-sampled transitions of
those new episodes, then ``batches_per_cycle`` learner updates at batch
``workers x batch_size``, then (by default) one Polyak target update. Per
epoch: ``workers x test_rollouts`` deterministic test episodes, one CSV row,
checkpoints.

Interrupts (Ctrl-C, SIGTERM) stop at the next cycle boundary with a checkpoint
of the exact state there; ``--resume`` continues from it. A SIGKILL loses at
most the epoch in progress: the last epoch-end checkpoint resumes exactly.

Under torchrun each process trains its share of the workers (herkit.distributed);
the ranks agree at every cycle boundary whether to stop, so they checkpoint together.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from herkit import checkpoint, demos, distributed
from herkit.config import Config, ConfigError, describe, from_dict, resolve
from herkit.distributed import SINGLE, World
from herkit.envs import probe
from herkit.her import Transitions, concat_transitions, sample_transitions
from herkit.learner import Learner, TensorBatch
from herkit.logger import TensorBoard, summary_line, write_progress
from herkit.normalizer import InputNormalizer
from herkit.policy import Policy
from herkit.replay import ReplayBuffer
from herkit.rollout import EnvPool, EpisodeBatch, Exploration, WorkerError, run_episodes, run_many
from herkit.timing import Timers

STREAMS = ("sample", "explore", "env", "test")


class TrainingError(RuntimeError):
    """Training stopped on a fault (non-finite loss, dead worker); the last good checkpoint is kept."""


class Interrupted(Exception):
    """Stopped by SIGINT / SIGTERM after writing a checkpoint."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def available_cores() -> int:
    """CPU cores this process may run on (its affinity mask, not the machine's count)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError("--device cuda, but torch sees no CUDA device (is this the CPU build of torch?)")
    return torch.device(name)


def versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": sys.version.split()[0]}
    for name in ("herkit", "torch", "numpy", "gymnasium", "gymnasium-robotics", "mujoco"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


def env_processes(setting: int | None, workers: int, overlap: bool, cores: int) -> int:
    """How many processes step the rollout envs: ``setting`` if given; with overlap (which needs
    them) one per worker up to the cores the learner leaves free; else one per worker when there
    are several and the cores outnumber them, else 0 (the learner's own).
    Where cores are scarce the pipe round trips cost more than stepping in parallel gains (README,
    Performance). Without overlap the episodes are the same either way.
    """
    if setting is not None:
        return setting
    if overlap:  # the learner keeps a core; the workers share the others
        return min(workers, max(1, cores - 1))
    return workers if 1 < workers < cores else 0


def git_commit() -> str | None:
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5, check=True
        )
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=here, capture_output=True, text=True, timeout=5)
        return out.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def default_run_dir(config: Config) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{config.env.env_id}-{config.agent.algo}-s{config.train.seed}-{stamp}"


@dataclass
class EpochAccumulator:
    """Sums of per-update metrics within an epoch (tensors: no device sync per update)."""

    sums: dict[str, Any] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)

    def add(self, metrics: dict[str, Any]) -> None:
        for key, value in metrics.items():
            self.sums[key] = self.sums.get(key, 0.0) + value
            self.counts[key] = self.counts.get(key, 0) + 1

    def mean(self, key: str) -> float:
        if not self.counts.get(key):
            return float("nan")
        return float(self.sums[key]) / self.counts[key]

    def state_dict(self) -> dict[str, Any]:
        return {"sums": {k: float(v) for k, v in self.sums.items()}, "counts": dict(self.counts)}

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> EpochAccumulator:
        return cls(sums=dict(state["sums"]), counts=dict(state["counts"]))


@dataclass
class Progress:
    """Counters saved with every checkpoint; ``cycle`` > 0 means mid-epoch."""

    epoch: int = 0  # completed epochs
    cycle: int = 0  # completed cycles of the epoch in progress
    env_steps: int = 0
    wall_s: float = 0.0
    best_success: float = -1.0
    rows: list[dict[str, Any]] = field(default_factory=list)


class Trainer:
    """Owns one run: env pool, buffer, normaliser, learner, policy, logs, checkpoints."""

    def __init__(
        self,
        config: Config,
        run_dir: Path,
        resume_state: dict[str, Any] | None = None,
        echo: Callable[[str], None] = print,
        world: World = SINGLE,
    ) -> None:
        self.spec, self.reward_fn = probe(config.env.env_id)
        self.config = resolve(config, self.spec.horizon)
        self.world = world
        self.run_dir, self.echo = run_dir, (echo if world.main else lambda _: None)
        self.device = resolve_device(distributed.device_for(world, self.config.train.device))
        cfg, t = self.config, self.config.train
        if t.workers % world.size:
            raise ConfigError(f"--workers {t.workers} does not split over {world.size} processes")
        if world.size > 1 and cfg.demos.record_demos:
            raise ConfigError("--record-demos records one process's test episodes; run it without torchrun")
        self.local_workers = t.workers // world.size
        self.batch_rows = cfg.total_batch_size // world.size  # this rank's share of every learner batch
        self.demo_rows = cfg.total_demo_batch // world.size
        self.cores = max(1, available_cores() // world.local_size)  # this rank's share of the machine
        # Set every time (torch's thread count is process-wide): all cores, or with overlap one
        # fewer, so the env workers stepping beside the learner do not fight it for cores.
        torch.set_num_threads(t.threads or max(1, self.cores - (1 if t.overlap else 0)))
        torch.set_flush_denormal(True)  # denormals slow the CPU update down measurably
        # Rank 0 draws what a single process would; the others their own streams.
        seeds = np.random.SeedSequence(t.seed if world.rank == 0 else [t.seed, world.rank]).spawn(len(STREAMS))
        self.rngs = {name: np.random.default_rng(s) for name, s in zip(STREAMS, seeds, strict=True)}
        self.demo_set: demos.DemoSet | None = None
        self.demo_buffer: ReplayBuffer | None = None
        if cfg.demos.demos:
            self.demo_set, self.demo_buffer = self._load_demos()
        demo_cfg = cfg.demos if self.demo_set is not None else None
        self.learner = Learner(
            self.spec,
            cfg.agent,
            self.device,
            seed=t.seed,
            demos=demo_cfg,
            workers=self.local_workers,
            grad_hook=distributed.average_gradients if world.size > 1 else None,
        )
        if world.size > 1:  # the same networks everywhere; each rank its own target-smoothing noise
            ln = self.learner
            distributed.broadcast_tensors(
                [*ln.actor.parameters(), *ln.critic.parameters(), *ln.actor_target.parameters()]
                + list(ln.critic_target.parameters())
            )
            ln.generator.manual_seed(t.seed + 1 + 1_000_003 * world.rank)
        self.normalizer = InputNormalizer(
            self.spec.obs_dim, self.spec.goal_dim, cfg.agent.clip_obs, cfg.agent.norm_eps, cfg.agent.clip_norm
        )
        self.policy = Policy(self.learner.actor, self.normalizer, self.spec, self.device)
        self.buffer = ReplayBuffer(self.spec, t.buffer_size, t.buffer_overwrite)
        self.exploration = Exploration(t.noise_eps, t.random_eps, self.spec.max_action)
        self.progress = Progress()
        self.accumulator = EpochAccumulator()
        self.stop_signal: int | None = None  # what this process's signal handler saw
        self.stop_now: int | None = None  # the signal every rank agreed at the last boundary to stop on
        self.pending_rngs: dict[str, Any] | None = None  # RNG states before an overlapped collection
        self.timers = Timers()
        self.buffer_file: str | None = None
        self.recorded = demos.empty(self.spec, self._demo_metadata()) if cfg.demos.record_demos else None
        if resume_state is not None:
            self._load_state(resume_state)
        elif self.demo_set is not None and cfg.demos.demo_normalizer:
            self._update_normalizer(self.demo_set.episodes)

    # ----------------------------------------------------------------- demos
    def _load_demos(self) -> tuple[demos.DemoSet, ReplayBuffer]:
        d = self.config.demos
        assert d.demos is not None
        demo_set = demos.load(d.demos, d.allow_pickle, self.spec.env_id, self.reward_fn)
        demos.check(demo_set, self.spec, source=f"demos {d.demos}")
        buffer = ReplayBuffer(self.spec, demo_set.n_transitions)
        buffer.store(demo_set.episodes, np.random.default_rng(0))
        self.echo(f"demos: {demo_set.summary()}")
        return demo_set, buffer

    def _demo_metadata(self) -> dict[str, Any]:
        from herkit import __version__

        return {
            "source_run": str(self.run_dir),
            "source_checkpoint": "test episodes during training",
            "algo": self.config.agent.algo,
            "herkit_version": __version__,
            "seed": self.config.train.seed,
        }

    def _record(self, batch: EpisodeBatch) -> None:
        """Keep the successful test episodes of this epoch (--record-demos) and write the set."""
        assert self.recorded is not None
        # The epoch being finished, numbered as in progress.csv (from 1).
        kept = demos.successful(batch, self.spec.env_id, self.reward_fn, epoch=self.progress.epoch + 1)
        self.recorded = demos.concat(self.recorded, kept)
        if self.recorded.n_episodes:
            demos.save(self.recorded, self.run_dir / "demos", self.spec)

    # ----------------------------------------------------------------- state
    def state_dict(self, buffer_sha: str | None) -> dict[str, Any]:
        """Everything to resume exactly; ``buffer_sha`` names the buffer snapshot (None: no snapshot)."""
        from herkit import __version__

        return {
            "herkit_version": __version__,
            "env_id": self.spec.env_id,
            "config": self.config.to_dict(),
            "policy": self.policy.state_dict(),
            "learner": self.learner.state_dict(),
            "rngs": {name: rng.bit_generator.state for name, rng in self.rngs.items()},
            "torch_rng": torch.get_rng_state(),
            "progress": dataclasses.asdict(self.progress),
            "accumulator": self.accumulator.state_dict(),
            "world": {"rank": self.world.rank, "size": self.world.size},
            "buffer": {
                "file": self.buffer_file if buffer_sha else None,
                "sha256": buffer_sha,
                "episodes": len(self.buffer),
            },
        }

    def _load_state(self, state: dict[str, Any]) -> None:
        saved = state["config"]["env"]["env_id"]
        if saved != self.spec.env_id:
            raise checkpoint.CheckpointError(f"checkpoint is for {saved}, not {self.spec.env_id}")
        if state.get("world", {"size": 1})["size"] != self.world.size:
            raise checkpoint.CheckpointError(f"checkpoint is from a run of {state['world']['size']} processes")
        self.learner.load_state_dict(state["learner"])
        self.normalizer.load_state_dict(state["policy"]["normalizer"])
        for name, rng in self.rngs.items():
            rng.bit_generator.state = state["rngs"][name]
        torch.set_rng_state(state["torch_rng"])
        self.progress = Progress(**state["progress"])
        self.accumulator = EpochAccumulator.from_state(state["accumulator"])
        if self.recorded is not None and (self.run_dir / "demos").exists():
            # Written before each epoch's checkpoint: drop episodes of epochs after the checkpoint.
            saved = demos.load_minari(str(self.run_dir / "demos"))
            self.recorded = demos.select(saved, saved.epochs <= self.progress.epoch)
        info = state["buffer"]
        if info["file"]:
            arrays = checkpoint.load_arrays(checkpoint_dir(self.run_dir, self.world) / info["file"], info["sha256"])
            self.buffer.load_state_arrays(arrays)
            self.buffer_file = info["file"]
        else:
            self.echo(
                f"resume: checkpoint has no replay buffer snapshot (--no-save-buffer); the buffer refills from "
                f"scratch, so this run will not match an uninterrupted one ({info['episodes']} episodes lost)"
            )

    def save_checkpoint(self, best: bool = False) -> None:
        """latest.pt (with a buffer snapshot) and, on a new best test success, best.pt."""
        try:
            self._save_checkpoint(best)
        except OSError as exc:  # a full disk, say: checkpoint.save leaves the previous files intact
            raise TrainingError(
                f"cannot write a checkpoint in {self.run_dir / 'checkpoints'}: {exc.strerror or exc}; "
                "the previous checkpoint is intact"
            ) from None

    def _save_checkpoint(self, best: bool) -> None:
        ckpt_dir = checkpoint_dir(self.run_dir, self.world)
        sha = None
        if self.config.train.save_buffer:
            # Name the snapshot by position; keep the previous one so latest.prev.pt stays resumable.
            name = f"buffer-e{self.progress.epoch:04d}-c{self.progress.cycle:03d}.npz"
            sha = checkpoint.save_arrays(ckpt_dir / name, self.buffer.state_arrays())
            previous, self.buffer_file = self.buffer_file, name
        else:
            previous, self.buffer_file = None, None
        checkpoint.save(ckpt_dir / "latest.pt", self.state_dict(sha))
        if best and self.world.main:  # the policy and state at the best test success; no buffer snapshot
            checkpoint.save(ckpt_dir / "best.pt", self.state_dict(None))
        self._prune_buffers(ckpt_dir, keep={self.buffer_file, previous})

    @staticmethod
    def _prune_buffers(ckpt_dir: Path, keep: set[str | None]) -> None:
        for path in ckpt_dir.glob("buffer-*.npz"):
            if path.name not in keep:
                path.unlink(missing_ok=True)

    # ------------------------------------------------------------------ loop
    @contextmanager
    def _signals(self) -> Iterator[None]:
        """SIGINT / SIGTERM set a flag; the loop checkpoints at the next cycle boundary.

        A second Ctrl-C stops at once (KeyboardInterrupt), leaving the last checkpoint.
        """

        def handler(signum: int, frame: Any) -> None:
            if self.stop_signal is not None and signum == signal.SIGINT:
                raise KeyboardInterrupt
            self.stop_signal = signum
            self.echo(f"\n{signal.Signals(signum).name}: finishing this cycle, then writing a checkpoint ...")

        old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield
        finally:
            for s, h in old.items():
                signal.signal(s, h)

    @contextmanager
    def _checkpoint_on_worker_failure(self, epoch_start: float) -> Iterator[None]:
        """If a rollout worker dies, checkpoint the state at the last cycle boundary and stop.

        Workers fail only inside env stepping, before the cycle stores episodes or updates
        anything, so restoring the RNG streams gives the exact state at that boundary.
        """
        snapshot = {name: rng.bit_generator.state for name, rng in self.rngs.items()}
        try:
            yield
        except WorkerError as exc:
            for name, rng in self.rngs.items():
                rng.bit_generator.state = snapshot[name]
            self.progress.wall_s += time.perf_counter() - epoch_start
            self.save_checkpoint()
            raise TrainingError(
                f"{exc}; checkpoint written at epoch {self.progress.epoch + 1} cycle {self.progress.cycle}, "
                f"continue with: herkit train --resume {self.run_dir}"
            ) from None

    def _sample(self) -> tuple[Transitions, np.ndarray | None]:
        """A learner batch: replay rows, then (with demos) ``total_demo_batch`` demo rows, and the demo mask."""
        h, total, n_demo = self.config.her, self.batch_rows, self.demo_rows
        prob, rng = h.replay_prob or 0.0, self.rngs["sample"]
        replay = self.buffer.sample(total - n_demo, h.replay_strategy, prob, self.reward_fn, rng)
        if self.demo_buffer is None:
            return replay, None
        demo_prob = prob if self.config.demos.demo_her else 0.0
        demo_rows = self.demo_buffer.sample(n_demo, h.replay_strategy, demo_prob, self.reward_fn, rng)
        is_demo = np.zeros(total, bool)
        is_demo[total - n_demo :] = True
        return concat_transitions([replay, demo_rows]), is_demo

    def _tensor_batch(self, tr: Transitions, is_demo: np.ndarray | None = None) -> TensorBatch:
        def put(x: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(x, np.float32)).to(self.device, non_blocking=True)

        return TensorBatch(
            inputs=put(self.normalizer(tr.obs, tr.goal)),
            next_inputs=put(self.normalizer(tr.next_obs, tr.goal)),
            action=put(tr.action),
            reward=put(tr.reward),
            is_demo=torch.from_numpy(is_demo).to(self.device) if is_demo is not None else None,
        )

    def _update_normalizer(self, episodes: dict[str, np.ndarray]) -> None:
        # Baselines: stats come from HER-sampled transitions of the new episodes, so the
        # goal statistics include relabelled goals.
        n = episodes["action"].shape[0]
        h = self.config.her
        tr = sample_transitions(
            episodes,
            n,
            n * self.spec.horizon,
            h.replay_strategy,
            h.replay_prob or 0.0,
            self.reward_fn,
            self.rngs["sample"],
        )
        self.normalizer.update(tr.obs, tr.goal, distributed.all_sum if self.world.size > 1 else None)

    def _collect(self, pool: EnvPool) -> EpisodeBatch:
        """This cycle's exploring episodes: stepped now, or (overlap) those started last cycle."""
        if not self.config.train.overlap:
            seeds = self.rngs["env"].integers(0, 2**31 - 1, size=pool.n_envs)
            return run_episodes(
                pool, self.spec, self.policy.act, seeds, self.exploration, self.rngs["explore"], timers=self.timers
            )
        if self.pending_rngs is None:  # nothing in flight: the first cycle of an epoch
            self._start_collect(pool)
        with self.timers("env"):
            batch = pool.collect_wait()
        self.pending_rngs = None
        return batch

    def _start_collect(self, pool: EnvPool) -> None:
        """Overlap: the workers step the next cycle's episodes with the current policy while the learner trains."""
        self.pending_rngs = {name: rng.bit_generator.state for name, rng in self.rngs.items()}
        seeds = self.rngs["env"].integers(0, 2**31 - 1, size=pool.n_envs)
        explore_seeds = self.rngs["explore"].integers(0, 2**31 - 1, size=len(pool.procs))
        pool.collect_start(self.policy.state_dict(), seeds, explore_seeds, self.exploration)

    def _drop_pending(self, pool: EnvPool) -> None:
        """Wait out an overlapped collection and forget it, as if it never started (before a checkpoint)."""
        if self.pending_rngs is not None:
            pool.collect_wait()
            for name, rng in self.rngs.items():
                rng.bit_generator.state = self.pending_rngs[name]
            self.pending_rngs = None

    def _cycle(self, pool: EnvPool) -> None:
        t = self.config.train
        batch = self._collect(pool)
        if t.overlap and self.progress.cycle + 1 < (t.cycles or 0):
            # Nothing is in flight across epoch ends, so epoch-end checkpoints stay exact.
            self._start_collect(pool)
        with self.timers("sample"):
            self.buffer.store(batch.episodes, self.rngs["sample"])
            self._update_normalizer(batch.episodes)
        self.progress.env_steps += pool.n_envs * self.spec.horizon * self.world.size
        self.accumulator.add({"train/success_rate": float(batch.success.mean(dtype=np.float64))})
        for _ in range(t.batches_per_cycle):
            with self.timers("sample"):
                tensor_batch = self._tensor_batch(*self._sample())
            with self.timers("learner"):
                metrics = self.learner.update(tensor_batch)
                self.accumulator.add(metrics)
        with self.timers("learner"):
            if self.config.agent.target_update == "cycle":
                self.learner.update_targets()
        losses = {k: self.accumulator.mean(k) for k in ("loss/critic", "loss/actor") if k in self.accumulator.counts}
        bad = {k: v for k, v in losses.items() if not np.isfinite(v)}
        # One collective per cycle: every rank learns whether any rank saw a bad loss or a signal.
        any_bad, signum = distributed.all_max(np.array([bool(bad), self.stop_signal or 0]))
        if any_bad:
            what = ", ".join(f"{k}={v}" for k, v in bad.items()) if bad else "losses on another rank"
            raise TrainingError(
                f"non-finite {what} at epoch {self.progress.epoch + 1}, "
                f"cycle {self.progress.cycle + 1}; stopped, last good checkpoint kept in {self.run_dir / 'checkpoints'}"
            )
        self.stop_now = int(signum) or None

    def _test(self, pool: EnvPool) -> tuple[float, float]:
        n = self.local_workers * self.config.train.test_rollouts
        if n == 0:
            return float("nan"), float("nan")
        test_timers = Timers()
        result = run_many(pool, self.spec, self.policy.act, n, self.rngs["test"], timers=test_timers)
        self.timers.seconds["test"] += sum(test_timers.seconds.values())
        if self.recorded is not None:
            self._record(result)
        # Every rank tests as many episodes: the mean over ranks is the mean over all episodes.
        means = np.array([result.success.mean(dtype=np.float64), result.returns.mean(dtype=np.float64)])
        success, returns = distributed.all_sum(means) / self.world.size
        return float(success), float(returns)

    def _finish_epoch(self, pool: EnvPool, epoch_start: float) -> dict[str, Any]:
        test_success, test_return = self._test(pool)
        self.progress.epoch += 1
        self.progress.cycle = 0
        epoch_s = time.perf_counter() - epoch_start
        self.progress.wall_s += epoch_s
        acc = self.accumulator
        row = {
            "epoch": self.progress.epoch,
            "env_steps": self.progress.env_steps,
            "updates": self.learner.updates,
            "wall_s": round(self.progress.wall_s, 3),
            "epoch_s": round(epoch_s, 3),
            "test/success_rate": test_success,
            "test/mean_return": test_return,
            "train/success_rate": acc.mean("train/success_rate"),
            "loss/critic": acc.mean("loss/critic"),
            "loss/actor": acc.mean("loss/actor"),
            "q/mean": acc.mean("q/mean"),
            "buffer/episodes": len(self.buffer),
        }
        if self.demo_set is not None:
            row["demo/bc_loss"] = acc.mean("demo/bc_loss")
            row["demo/q_filter_pass"] = acc.mean("demo/q_filter_pass")
        if self.recorded is not None:
            row["demos/recorded"] = self.recorded.n_episodes
        if self.world.size > 1:  # the run's numbers, not rank 0's: means (and the buffer total) over ranks
            names: tuple[str, ...] = ("train/success_rate", "loss/critic", "loss/actor", "q/mean")
            keys = [k for k in (*names, "demo/bc_loss", "demo/q_filter_pass") if k in row]
            values = distributed.all_sum(np.array([row[k] for k in keys] + [row["buffer/episodes"]]))
            row.update({k: float(v) / self.world.size for k, v in zip(keys, values[:-1], strict=True)})
            row["buffer/episodes"] = int(values[-1])
        self.accumulator = EpochAccumulator()
        # Where the epoch's time went; the checkpoint and log time of an epoch shows in the next row.
        row.update({f"time/{k}_s": round(v, 3) for k, v in sorted(self.timers.pop().items())})
        self.progress.rows.append(row)
        # Ties go to the later epoch: equally good on the test episodes, and trained longer.
        best = test_success >= self.progress.best_success
        if best:
            self.progress.best_success = test_success
        with self.timers("checkpoint"):
            self.save_checkpoint(best=best)
            if self.world.main:
                write_progress(self.run_dir / "progress.csv", self.progress.rows)
        self.stop_now = int(distributed.all_max(np.array([self.stop_signal or 0]))[0]) or None
        return row

    def solved(self) -> bool:
        """The last epoch's test success reached ``stop_at_success`` (the run is finished)."""
        return solved(self.progress.rows, self.config.train.stop_at_success)

    def write_run_files(self, argv: list[str] | None = None) -> None:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        meta = {
            "config": self.config.to_dict(),
            "env_spec": dataclasses.asdict(self.spec),
            "versions": versions(),
            "git_commit": git_commit(),
            "argv": argv or sys.argv,
            "device": str(self.device),
            "torch_threads": torch.get_num_threads(),
        }
        checkpoint.atomic_write_text(self.run_dir / "config.json", json.dumps(meta, indent=2))
        checkpoint.atomic_write_text(self.run_dir / "config.toml", describe(self.config) + "\n")

    def run(self) -> list[dict[str, Any]]:
        """Train to ``epochs``; returns the progress rows. Raises Interrupted / TrainingError."""
        t = self.config.train
        main = self.world.main
        if self.progress.rows and main:
            write_progress(self.run_dir / "progress.csv", self.progress.rows)  # drop rows past the checkpoint
        purge = self.progress.epoch + 1 if self.progress.epoch else None
        tb = TensorBoard(self.run_dir / "tb" if main else None, purge_step=purge)
        n_envs = self.local_workers * t.rollouts_per_worker
        try:
            with (
                self._signals(),
                EnvPool(
                    self.spec.env_id,
                    n_envs,
                    processes=env_processes(t.env_processes, self.local_workers, t.overlap, self.cores),
                    fast_obs=self.config.env.fast_obs,
                ) as pool,
            ):
                while self.progress.epoch < t.epochs and not self.solved():
                    epoch_start = time.perf_counter()
                    bar = tqdm(
                        total=t.cycles,
                        initial=self.progress.cycle,
                        desc=f"epoch {self.progress.epoch + 1}/{t.epochs}",
                        unit="cycle",
                        leave=False,
                        disable=None if main else True,
                        file=sys.stderr,
                    )
                    while self.progress.cycle < (t.cycles or 0):
                        with self._checkpoint_on_worker_failure(epoch_start):
                            self._cycle(pool)
                        self.progress.cycle += 1
                        bar.update(1)
                        if self.stop_now is not None:
                            bar.close()
                            self._drop_pending(pool)
                            self.progress.wall_s += time.perf_counter() - epoch_start
                            self.save_checkpoint()
                            raise Interrupted(self.stop_now)
                    bar.close()
                    with self._checkpoint_on_worker_failure(epoch_start):
                        row = self._finish_epoch(pool, epoch_start)
                    tb.log(row)
                    self.echo(summary_line(row, t.epochs))
                    if self.stop_now is not None:
                        raise Interrupted(self.stop_now)
        finally:
            tb.close()
        return self.progress.rows


def solved(rows: list[dict[str, Any]], stop_at_success: float | None) -> bool:
    """Whether a run with these progress rows stopped on reaching ``stop_at_success``."""
    return stop_at_success is not None and bool(rows) and rows[-1]["test/success_rate"] >= stop_at_success


def checkpoint_dir(run_dir: Path, world: World = SINGLE) -> Path:
    """Rank 0's checkpoints (the ones eval, render and load_policy read), or another rank's own."""
    return run_dir / "checkpoints" if world.rank == 0 else run_dir / "checkpoints" / f"rank{world.rank}"


def processes_of(run_dir: Path) -> int:
    """How many processes trained ``run_dir`` (from rank 0's latest checkpoint)."""
    if not run_dir.is_dir():
        raise checkpoint.CheckpointError(f"no run directory at {run_dir}")
    state = checkpoint.load(checkpoint_dir(run_dir) / "latest.pt")
    return int(state.get("world", {}).get("size", 1))


def load_resume_state(run_dir: Path, world: World = SINGLE) -> tuple[Config, dict[str, Any]]:
    """The config and state to resume ``run_dir`` from its latest good checkpoint.

    Under torchrun the ranks must resume from the same cycle boundary. A kill while they were
    writing can leave some a checkpoint ahead; those fall back to their previous one.
    """
    if not run_dir.is_dir():
        raise checkpoint.CheckpointError(f"no run directory at {run_dir}")
    path = checkpoint_dir(run_dir, world) / "latest.pt"
    if world.rank > 0 and not path.exists() and not path.with_name("latest.prev.pt").exists():
        path = checkpoint_dir(run_dir) / "latest.pt"  # no checkpoint of this rank: rank 0's says why
    state = checkpoint.load(path)
    trained_by = int(state.get("world", {}).get("size", 1))
    if trained_by != world.size:  # every rank sees this before the first collective
        raise checkpoint.CheckpointError(
            f"{run_dir} was trained by {trained_by} process(es); resume it with as many "
            f"(herkit train --resume starts them itself), not {world.size}"
        )
    if world.size == 1:
        return from_dict(state["config"]), state

    def position(s: dict[str, Any]) -> tuple[int, int]:
        return int(s["progress"]["epoch"]), int(s["progress"]["cycle"])

    common = min(distributed.gather_objects(position(state)))
    previous = path.with_name("latest.prev.pt")
    if position(state) != common and previous.exists():
        state = checkpoint.load(previous)
    positions = distributed.gather_objects(position(state))
    if len(set(positions)) > 1:
        raise checkpoint.CheckpointError(
            f"the ranks' checkpoints in {run_dir} are at different points (epoch, cycle): {positions}"
        )
    return from_dict(state["config"]), state
