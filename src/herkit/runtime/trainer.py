"""The training loop: epochs of cycles of (rollouts, normaliser update, updates).

Per cycle (Baselines' HER): every env runs one exploring episode, the episodes
go to the buffer, the normalisers are updated from HER-sampled transitions of
those new episodes, then ``batches_per_cycle`` learner updates at batch
``workers x batch_size``, then (on the Fetch tasks, by default) one Polyak target update. Per
epoch: ``workers x test_rollouts`` deterministic test episodes, one CSV row,
checkpoints.

A stop request (Ctrl-C, SIGTERM: :mod:`herkit.runtime.signals`) stops at the next cycle
boundary with a checkpoint of the exact state there; ``--resume`` continues from
it. A SIGKILL loses at most the epoch in progress: the last epoch-end checkpoint
resumes exactly.

Under torchrun each process trains its share of the workers (herkit.runtime.distributed);
the ranks agree at every cycle boundary whether to stop, so they checkpoint together.
"""

from __future__ import annotations

import dataclasses
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from herkit.agents.base import make_learner
from herkit.agents.exploration import make_exploration
from herkit.agents.normalizer import InputNormalizer
from herkit.agents.policy import Policy
from herkit.core import faults, registry
from herkit.core.config import AUTO, Config, ConfigError, resolve
from herkit.core.envs import made_in_this_process_only, probe
from herkit.core.errors import TrainingError
from herkit.core.machine import available_cores, bf16_kernels, peak_rss_mb, resolve_device
from herkit.core.timing import Timers
from herkit.data import demos
from herkit.data.batches import BatchSampler
from herkit.data.replay import ReplayBuffer
from herkit.runtime import distributed
from herkit.runtime.collect import Collector
from herkit.runtime.distributed import SINGLE, World
from herkit.runtime.logger import TensorBoard, summary_line, write_progress
from herkit.runtime.progress import DEMO_METRICS, EpochAccumulator, Progress, epoch_row, mean_over_ranks, solved
from herkit.runtime.rollout import EnvPool, WorkerError, default_rollout_processes, run_many
from herkit.runtime.rundir import RunDir
from herkit.runtime.signals import Interrupted, StopRequest
from herkit.runtime.state import Checkpoints, capture, restore
from herkit.runtime.threads import ThreadChooser

STREAMS = ("sample", "explore", "env", "test")
# Called after each epoch's checkpoint with the epoch's progress row and the policy; False stops the run.
EpochCallback = Callable[[dict[str, Any], Policy], bool | None]


def set_threads(threads: int | None, cores: int, overlap: bool) -> None:
    """Set every time (torch's thread count is process-wide): ``threads``, else all ``cores``, or with
    overlapped rollouts one fewer, so the env workers stepping beside the learner do not fight it."""
    torch.set_num_threads(threads or max(1, cores - (1 if overlap else 0)))
    torch.set_flush_denormal(True)  # denormals slow the CPU update down measurably


def rng_streams(seed: int, rank: int) -> dict[str, np.random.Generator]:
    """One numpy stream per use (STREAMS); rank 0 draws what a single process would, the others their own."""
    seeds = np.random.SeedSequence(seed if rank == 0 else [seed, rank]).spawn(len(STREAMS))
    return {name: np.random.default_rng(s) for name, s in zip(STREAMS, seeds, strict=True)}


class Trainer:
    """Wires one run's parts together and runs its epochs and cycles."""

    def __init__(
        self,
        config: Config,
        run_dir: Path,
        resume_state: dict[str, Any] | None = None,
        echo: Callable[[str], None] = print,
        world: World = SINGLE,
    ) -> None:
        self.spec, self.reward_fn = probe(config.env.env_id, config.env.env_kwargs)
        if world.size > 1 and config.train.processes != world.size:  # under torchrun: its count, as --help says
            config = dataclasses.replace(config, train=dataclasses.replace(config.train, processes=world.size))
        self.device = resolve_device(distributed.device_for(world, config.train.device))
        kernels = bf16_kernels(self.device)
        self.config = cfg = resolve(config, self.spec, bf16_kernels=kernels)
        t = cfg.train
        self.world, self.paths = world, RunDir(run_dir)
        self.echo = echo if world.main else lambda _: None
        # how the first line names the precision: "auto" says what it chose, and why where it chose fp32
        self.precision_note = (
            ""
            if config.agent.precision is not AUTO
            else (" (auto)" if kernels else f" (auto: no bf16 kernels on this {self.device.type})")
        )
        if cfg.agent.precision != "fp32" and not kernels and world.main:
            warnings.warn(
                f"precision {cfg.agent.precision} on a {self.device.type} without bf16 kernels: its bf16 matmuls "
                "are emulated, ~60x slower than fp32 (--precision fp32, or auto, is the fast one here)",
                stacklevel=2,
            )
        if t.workers % world.size:
            raise ConfigError(f"--workers {t.workers} does not split over {world.size} processes")
        if world.size > 1 and cfg.demos.record_demos:
            raise ConfigError("--record-demos records one process's test episodes; run it without torchrun")
        self.local_workers = t.workers // world.size
        self.cores = max(1, available_cores() // world.local_size)  # this rank's share of the machine
        set_threads(t.threads, self.cores, t.overlap_rollouts)
        # on a GPU the updates are timed as their launches: the count stays as set
        fixed = t.threads if self.device.type == "cpu" else torch.get_num_threads()
        self.threads = ThreadChooser(fixed, torch.get_num_threads())
        self.rngs = rng_streams(t.seed, world.rank)

        self.demo_set, demo_buffer = None, None
        if cfg.demos.dataset:
            self.demo_set, demo_buffer = demos.for_training(cfg.demos, self.spec, self.reward_fn)
            self.echo(f"demos: {self.demo_set.summary()}")
        self.learner = make_learner(
            self.spec,
            cfg.agent,
            self.device,
            seed=t.seed,
            demos=cfg.demos if self.demo_set is not None else None,
            workers=self.local_workers,
            grad_hook=distributed.average_gradients if world.size > 1 else None,
        )
        if world.size > 1:  # the same networks everywhere; each rank its own target-smoothing noise
            distributed.broadcast_tensors(self.learner.networks_parameters())
            self.learner.generator.manual_seed(t.seed + 1 + 1_000_003 * world.rank)
        a = cfg.agent
        self.normalizer = InputNormalizer(self.spec.obs_dim, self.spec.goal_dim, a.clip_obs, a.norm_eps, a.clip_norm)
        self.policy = Policy(self.learner.actor, self.normalizer, self.spec, self.device)
        self.buffer = ReplayBuffer(self.spec, self.local_workers * t.buffer_size, t.buffer_overwrite)
        self.batches = BatchSampler(
            self.buffer,
            self.normalizer,
            cfg.her,
            self.reward_fn,
            self.rngs["sample"],
            self.device,
            rows=cfg.total_batch_size // world.size,  # this rank's share of every learner batch
            demo_buffer=demo_buffer,
            demo_rows=cfg.total_demo_batch // world.size,
            demo_her=cfg.demos.demo_her,
            reduce=distributed.all_sum if world.size > 1 else None,
        )
        self.algo = registry.get(a.algo)
        self.exploration = make_exploration(self.algo.exploration, t.noise_eps, t.random_eps, self.spec.max_action)
        self.checkpoints = Checkpoints(self.paths, world, t.save_buffer)
        self.progress = Progress()
        self.accumulator = EpochAccumulator()
        self.timers = Timers()
        self.stop = StopRequest()  # what this process was asked; run() takes the caller's
        self.stop_now: int | None = None  # the signal every rank agreed at the last boundary to stop on
        self.on_epoch: EpochCallback | None = None
        self.stopped_by_callback = False
        self.recorder = None
        if cfg.demos.record_demos:
            meta = demos.source_metadata(run_dir, "test episodes during training", a.algo, t.seed)
            self.recorder = demos.DemoRecorder(self.spec, self.reward_fn, self.paths.demos, meta)
        if resume_state is not None:
            restore(self, resume_state)
        elif self.demo_set is not None and cfg.demos.demo_normalizer:
            self.batches.update_normalizer(self.demo_set.episodes)

    # ----------------------------------------------------------------- state
    def state_dict(self) -> dict[str, Any]:
        """Everything to resume exactly but the replay buffer, which the checkpoint snapshots beside it."""
        return capture(self)

    def save_checkpoint(self, best: bool = False) -> None:
        """latest.pt (with a buffer snapshot) and, on a new best test success, best.pt."""
        position = (self.progress.epoch, self.progress.cycle)
        self.checkpoints.save(self.state_dict(), self.buffer, position, best)

    def solved(self) -> bool:
        """The last epoch's test success reached ``stop_at_success`` (the run is finished)."""
        return solved(self.progress.rows, self.config.train.stop_at_success)

    def write_run_files(self, argv: list[str] | None = None) -> None:
        self.paths.write_metadata(self.config, self.spec, str(self.device), torch.get_num_threads(), argv or sys.argv)

    # ------------------------------------------------------------------ loop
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
                f"continue with: herkit train --resume {self.paths.path}"
            ) from None

    def _cycle(self, collector: Collector) -> None:
        t = self.config.train
        batch = collector.collect(start_next=self.progress.cycle + 1 < t.cycles)
        faults.point("cycle.collected")
        with self.timers("sample"):
            self.batches.store(batch.episodes)
        steps = int(batch.episodes["lengths"].sum())  # episodes may end before the time limit
        self.progress.env_steps += int(distributed.all_sum(np.array([steps]))[0]) if self.world.size > 1 else steps
        self.accumulator.add({"train/success_rate": float(batch.success.mean(dtype=np.float64))})
        cycle, updates = self.progress.cycle, t.batches_per_cycle
        for update in range(updates):
            faults.point("cycle.update")
            with self.timers("sample"):
                tensor_batch = self.batches.next_batch()
            with self.threads.running(cycle, update, updates), self.timers("learner"):
                self.accumulator.add(self.learner.update(tensor_batch))
        with self.timers("learner"):
            self.learner.end_cycle()
        losses = {k: self.accumulator.mean(k) for k in ("loss/critic", "loss/actor") if k in self.accumulator.counts}
        bad = {k: v for k, v in losses.items() if not np.isfinite(v)}
        # One collective per cycle: every rank learns whether any rank saw a bad loss or a signal.
        any_bad, signum = distributed.all_max(np.array([bool(bad), self.stop.signum or 0]))
        if any_bad:
            what = ", ".join(f"{k}={v}" for k, v in bad.items()) if bad else "losses on another rank"
            raise TrainingError(
                f"non-finite {what} at epoch {self.progress.epoch + 1}, cycle {self.progress.cycle + 1}; "
                f"stopped, last good checkpoint kept in {self.paths.checkpoints()}"
            )
        self.stop_now = int(signum) or None

    def _test(self, pool: EnvPool) -> tuple[float, float]:
        n = self.local_workers * self.config.train.test_rollouts
        if n == 0:
            return float("nan"), float("nan")
        test_timers = Timers()
        result = run_many(pool, self.spec, self.policy.act, n, self.rngs["test"], timers=test_timers)
        self.timers.seconds["test"] += sum(test_timers.seconds.values())
        if (recorder := self.recorder) is not None:  # epochs numbered as in progress.csv
            self.checkpoints.guard(lambda: recorder.add(result, epoch=self.progress.epoch + 1))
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
        row = self._epoch_row(epoch_s, test_success, test_return)
        self.accumulator = EpochAccumulator()
        # Where the epoch's time went; the checkpoint and log time of an epoch shows in the next row.
        row.update({f"time/{k}_s": round(v, 3) for k, v in sorted(self.timers.pop().items())})
        row["mem/peak_rss_mb"] = peak_rss_mb()  # this process's, so far (what the machine must hold)
        row["time/threads"] = self.threads.choice  # the learner's threads after the epoch's probes
        self.progress.rows.append(row)
        # Ties go to the later epoch: equally good on the test episodes, and trained longer.
        best = test_success >= self.progress.best_success
        if best:
            self.progress.best_success = test_success
        with self.timers("checkpoint"):
            self.save_checkpoint(best=best)
            faults.point("epoch.checkpointed")
            if self.world.main:
                self.checkpoints.guard(lambda: write_progress(self.paths.progress, self.progress.rows))
        self.stop_now = int(distributed.all_max(np.array([self.stop.signum or 0]))[0]) or None
        return row

    def _epoch_row(self, epoch_s: float, test_success: float, test_return: float) -> dict[str, Any]:
        extra = [*self.algo.metrics, *(DEMO_METRICS if self.demo_set is not None else ())]
        counters = {"updates": self.learner.updates, "buffer/episodes": len(self.buffer)}
        if self.recorder is not None:
            counters["demos/recorded"] = self.recorder.n_episodes
        row = epoch_row(self.progress, self.accumulator, epoch_s, test_success, test_return, counters, extra)
        if self.world.size > 1:  # the run's numbers, not rank 0's: means (and the buffer total) over ranks
            mean_over_ranks(row, [k for k in extra if k not in self.algo.rank_equal], self.world.size)
        return row

    def run(self, stop: StopRequest | None = None, on_epoch: EpochCallback | None = None) -> list[dict[str, Any]]:
        """Train to ``epochs`` (or ``stop_at_success``); returns the progress rows.

        ``stop``: set by a signal handler (:func:`herkit.runtime.signals.stop_on_signals`) to stop at the next
        cycle boundary with a checkpoint. ``on_epoch(row, policy)``: called after each epoch's checkpoint
        (on rank 0); False stops the run there. Raises Interrupted / TrainingError.
        """
        self.stop = stop if stop is not None else self.stop
        self.on_epoch = on_epoch
        t = self.config.train
        main = self.world.main
        if self.progress.rows and main:
            write_progress(self.paths.progress, self.progress.rows)  # drop rows past the checkpoint
        purge = self.progress.epoch + 1 if self.progress.epoch else None
        tb = TensorBoard(self.paths.tensorboard if main else None, purge_step=purge)
        envs = self.local_workers * t.rollouts_per_worker
        processes = default_rollout_processes(
            t.rollout_processes,
            workers=self.local_workers,
            overlap=t.overlap_rollouts,
            cores=self.cores,
            envs=envs,
            spawnable=not made_in_this_process_only(self.spec.env_id),
        )
        try:
            with EnvPool(
                self.spec.env_id,
                envs,
                processes=processes,
                fast_obs=self.config.env.fetch_fast_obs,
                kwargs=self.spec.env_kwargs,
            ) as pool:
                collector = Collector(
                    pool, self.spec, self.policy, self.exploration, self.rngs, t.overlap_rollouts, self.timers
                )
                while self.progress.epoch < t.epochs and not self.solved() and not self.stopped_by_callback:
                    self._epoch(pool, collector, tb)
        finally:
            tb.close()
        return self.progress.rows

    def _epoch(self, pool: EnvPool, collector: Collector, tb: TensorBoard) -> None:
        t = self.config.train
        epoch_start = time.perf_counter()
        bar = tqdm(
            total=t.cycles,
            initial=self.progress.cycle,
            desc=f"epoch {self.progress.epoch + 1}/{t.epochs}",
            unit="cycle",
            leave=False,
            disable=None if self.world.main else True,
            file=sys.stderr,
        )
        while self.progress.cycle < t.cycles:
            with self._checkpoint_on_worker_failure(epoch_start):
                self._cycle(collector)
            self.progress.cycle += 1
            bar.update(1)
            if self.stop_now is not None:
                bar.close()
                collector.drop_pending()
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
        if self.on_epoch is not None:
            stop = self.world.main and self.on_epoch(row, self.policy) is False
            self.stopped_by_callback = bool(distributed.all_max(np.array([stop]))[0]) if self.world.size > 1 else stop
