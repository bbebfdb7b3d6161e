"""Facts of the machine a run is on: the cores this process may use, the learner's device, whether
that device computes bf16 at speed."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

from herkit.core.config import ConfigError

if TYPE_CHECKING:
    import torch


# A sweep tells each run how many cores are its own (``jobs`` runs share the machine); the run then
# picks its torch threads and rollout processes within them, as on a machine of that size.
CORES_VARIABLE = "HERKIT_CORES"


def peak_rss_mb() -> float:
    """The highest resident set size of this process so far, in MB (Linux reports it in KB)."""
    import resource

    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)


def available_cores() -> int:
    """CPU cores this process may use: its affinity mask, or fewer if HERKIT_CORES says so."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    share = os.environ.get(CORES_VARIABLE, "")
    return max(1, min(cores, int(share))) if share.isdigit() else cores


def resolve_device(name: str) -> torch.device:
    """``auto`` is CUDA where torch sees a GPU, else the CPU; ``cuda`` without one is a ConfigError."""
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError("--device cuda, but torch sees no CUDA device (is this the CPU build of torch?)")
    return torch.device(name)


def bf16_kernels(device: torch.device) -> bool:
    """Whether ``device`` has bf16 matmul kernels, so that ``--precision bf16`` / ``bf16-hidden`` can
    be faster than fp32: a CUDA GPU that supports bf16 (Ampere on), or a CPU for which oneDNN has bf16
    kernels (AVX-512 or AMX). A CPU with AVX2 only has none: there torch emulates each bf16 product.
    On an AMD EPYC Zen 3 (torch 2.13, one thread beside a training) a 1024 x 256 x 256 matmul took 438
    ms in bf16 against 10.7 ms in fp32, and an update at batch 1,024 5.4 s in bf16-hidden against 95 ms
    in fp32 (TQC; TD3 4.0 s against 60 ms: docs/benchmarks/update-avx2.json)."""
    import torch

    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if device.type != "cpu":
        return False
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # a torch without oneDNN: no bf16 kernels either
        return False
