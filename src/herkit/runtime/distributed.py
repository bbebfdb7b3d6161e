"""One run over several processes with ``torch.distributed`` (the role MPI had in Baselines' HER).

Launch ``herkit train`` under ``torchrun``; each process (rank) owns ``workers / world size``
of the workers: their envs, its own replay buffer and its share of the batch. Before every
optimiser step the ranks average their gradients (one all-reduce of all gradients at once),
so the networks, started identical, stay identical; the normalisers add up every rank's
statistics, as Baselines' MPI normaliser did. Rank 0 writes the logs and the checkpoint the
other commands read; each rank keeps its own buffer and random streams in its own checkpoint.

``herkit train --processes N`` starts the N ranks on this machine itself (``launch``); for
several machines, start ``herkit train`` under torchrun on each.

Everything here is a no-op for a single process (``SINGLE``), so the trainer calls it
unconditionally.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from datetime import timedelta
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

TIMEOUT = timedelta(minutes=10)  # how long a rank waits for the others in a collective


@dataclass(frozen=True)
class World:
    """This process's place in the run: global rank and size, and the same within its machine."""

    rank: int = 0
    size: int = 1
    local_rank: int = 0
    local_size: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0


SINGLE = World()  # one process: what herkit is without torchrun


def from_env(environ: Mapping[str, str] = os.environ) -> World:
    """The world torchrun describes in RANK / WORLD_SIZE / LOCAL_RANK / LOCAL_WORLD_SIZE (else one process)."""
    size = int(environ.get("WORLD_SIZE", "1"))
    if size <= 1:
        return SINGLE
    return World(
        rank=int(environ["RANK"]),
        size=size,
        local_rank=int(environ.get("LOCAL_RANK", "0")),
        local_size=int(environ.get("LOCAL_WORLD_SIZE", str(size))),
    )


def device_for(world: World, name: str) -> str:
    """The device name a rank trains on: with CUDA and several local ranks, one GPU each."""
    cuda = name == "cuda" or (name == "auto" and torch.cuda.is_available())
    if cuda and world.local_size > 1:
        return f"cuda:{world.local_rank % max(1, torch.cuda.device_count())}"
    return name


def init(world: World, device: str) -> None:
    """Join the process group: gloo for CPU tensors, and nccl for CUDA ones where there is CUDA."""
    if world.size == 1 or dist.is_initialized():
        return
    # torch._dynamo, imported the first time an optimiser is built, keeps references to the process
    # group that is up when it is imported; then destroy_process_group leaves gloo's threads running
    # into the interpreter's exit, where a rank can abort ("terminate called without an active
    # exception", status 134). Imported before the group exists, it holds none.
    import torch._dynamo  # noqa: F401

    if torch.cuda.is_available():
        if device.startswith("cuda"):
            torch.cuda.set_device(torch.device(device))
        dist.init_process_group("cpu:gloo,cuda:nccl", timeout=TIMEOUT)
    else:
        dist.init_process_group("gloo", timeout=TIMEOUT)


def shutdown(clean: bool = True) -> None:
    """Leave the process group; ``clean``: after the others are done too (gloo can abort a
    process whose peer tears its connections down first)."""
    if not dist.is_initialized():
        return
    if clean:
        dist.barrier()
    dist.destroy_process_group()


def average_gradients(params: Iterable[torch.nn.Parameter]) -> None:
    """Replace every gradient by its mean over the ranks: one flat all-reduce (the learner's grad_hook)."""
    grads = [p.grad for p in params if p.grad is not None]
    if not grads or not dist.is_initialized():
        return
    flat = torch.cat([g.reshape(-1) for g in grads])
    dist.all_reduce(flat)
    flat /= dist.get_world_size()
    offset = 0
    for g in grads:
        g.copy_(flat[offset : offset + g.numel()].view_as(g))
        offset += g.numel()


def _all_reduce(values: np.ndarray, op: Any) -> np.ndarray:
    if not dist.is_initialized():
        return np.asarray(values, np.float64)
    t = torch.from_numpy(np.asarray(values, np.float64).copy())
    dist.all_reduce(t, op=op)
    return t.numpy()


def all_sum(values: np.ndarray) -> np.ndarray:
    """Elementwise sum over the ranks, in float64 (the input itself for one process)."""
    return _all_reduce(values, dist.ReduceOp.SUM)


def all_max(values: np.ndarray) -> np.ndarray:
    """Elementwise maximum over the ranks (flags that any rank raised: a signal, a bad loss)."""
    return _all_reduce(values, dist.ReduceOp.MAX)


def broadcast_tensors(tensors: Iterable[torch.Tensor]) -> None:
    """Overwrite ``tensors`` in place with rank 0's (network weights at the start of a run)."""
    if not dist.is_initialized():
        return
    for t in tensors:
        dist.broadcast(t.data, src=0)


def broadcast_object(obj: Any) -> Any:
    """Rank 0's value of a picklable ``obj`` on every rank."""
    if not dist.is_initialized():
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def gather_objects(obj: Any) -> list[Any]:
    """Every rank's ``obj``, in rank order."""
    if not dist.is_initialized():
        return [obj]
    out: list[Any] = [None] * dist.get_world_size()
    dist.all_gather_object(out, obj)
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def launch(n: int, argv: list[str], grace_s: float = 30.0) -> int:
    """Run ``herkit ARGV`` as ``n`` ranks on this machine and wait for all of them.

    What ``torchrun --standalone --nproc-per-node n`` does, without its traceback on Ctrl-C:
    SIGINT / SIGTERM go to every rank (each in its own session, so a terminal's Ctrl-C is not
    delivered twice), and they stop together at the next cycle boundary. If a rank fails, the
    others get ``grace_s`` to notice the broken collective, then are killed. Returns the first
    non-zero exit status (128 + N for a rank killed by signal N), else 0.
    """
    env = {
        **os.environ,
        "MASTER_ADDR": "127.0.0.1",
        "MASTER_PORT": str(_free_port()),
        "WORLD_SIZE": str(n),
        "LOCAL_WORLD_SIZE": str(n),
    }
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "herkit", *argv],
            env={**env, "RANK": str(rank), "LOCAL_RANK": str(rank)},
            start_new_session=True,
        )
        for rank in range(n)
    ]

    def forward(signum: int, frame: Any) -> None:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signum)

    old = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM)}
    failed_at: float | None = None
    try:
        while any(p.poll() is None for p in procs):
            if failed_at is None and any(p.poll() not in (None, 0) for p in procs):
                failed_at = time.monotonic()
            if failed_at is not None and time.monotonic() - failed_at > grace_s:
                for p in procs:
                    if p.poll() is None:
                        p.kill()
            time.sleep(0.1)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    codes = [128 - c if c < 0 else c for c in (p.wait() for p in procs)]
    return next((c for c in codes if c != 0), 0)
