from __future__ import annotations

import csv
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

from herkit.core.envs import EnvSpec

ROOT = Path(__file__).resolve().parents[1]

# No per-example deadline: on a 2-core machine shared with a training run an example can take longer
# than hypothesis's 200 ms, and a deadline failure there says nothing about the code.
settings.register_profile("herkit", deadline=None)
settings.load_profile("herkit")


def herkit_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "herkit", *args]


def run_herkit(*args: str, timeout: float = 600, **kwargs) -> subprocess.CompletedProcess[str]:
    """Run the real CLI in a subprocess (exit codes, signals, output as a user sees them)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.run(herkit_cmd(*args), capture_output=True, text=True, timeout=timeout, env=env, **kwargs)


STARTED: list[subprocess.Popen[str]] = []  # by popen(), in this test


def popen(cmd: list[str], **kwargs) -> subprocess.Popen[str]:
    """Start ``cmd`` unbuffered with its output piped, and return at once (to signal or kill it
    mid-run). A process still running when its test ends (a test that failed before it stopped it)
    is stopped then."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, **kwargs)
    STARTED.append(proc)
    return proc


def start(*args: str) -> subprocess.Popen[str]:
    """Start the real CLI (popen)."""
    return popen(herkit_cmd(*args))


@pytest.fixture(autouse=True)
def _no_started_process_outlives_its_test():
    yield
    while STARTED:
        proc = STARTED.pop()
        if proc.poll() is None:
            proc.send_signal(signal.SIGCONT)  # in case the test stopped it
            proc.terminate()  # herkit stops at the next cycle boundary (a launcher forwards it to its ranks)
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def epoch_line(epoch: int) -> re.Pattern[str]:
    """The summary line of ``epoch``, whatever the budget (``epoch    2/1000``: the number is padded to its width)."""
    return re.compile(rf"\bepoch +{epoch}/\d+ \|")


HANG_S = 900  # wait_for_line kills a process silent for this long


def wait_for_line(proc: subprocess.Popen[str], text: str | re.Pattern[str], timeout: float = 120) -> None:
    """Read the process's stdout until a line contains ``text`` (or matches it, for a compiled pattern),
    for ``timeout`` seconds of lines that do not. A process that prints nothing more would block the
    read forever: it is killed after ``HANG_S`` (a loaded machine may be slow, never that slow)."""
    deadline = time.monotonic() + timeout
    watchdog = threading.Timer(max(timeout, HANG_S), proc.kill)
    watchdog.start()
    try:
        while time.monotonic() < deadline:
            line = proc.stdout.readline() if proc.stdout else ""
            if text.search(line) if isinstance(text, re.Pattern) else text in line:
                return
            if not line and proc.poll() is not None:
                why = "killed: silent for too long" if not watchdog.is_alive() else "process ended"
                raise AssertionError(f"{why} before {text!r}: {proc.stderr.read() if proc.stderr else ''}")
        raise AssertionError(f"no {text!r} within {timeout} s")
    finally:
        watchdog.cancel()


TIMING = ("wall_s", "epoch_s", "time/", "mem/")


def rows(run_dir: Path, timing: bool = False) -> list[dict[str, str]]:
    """A run's progress.csv as text rows (without the wall-clock columns unless ``timing``)."""
    with open(Path(run_dir) / "progress.csv") as f:
        return [{k: v for k, v in r.items() if timing or not k.startswith(TIMING)} for r in csv.DictReader(f)]


def column(run_dir: Path, name: str) -> list[float]:
    return [float(r[name]) for r in rows(run_dir, timing=True)]


def reference_and_interrupted(
    tmp_path: Path, args: tuple[str, ...], epochs: int, after: int = 1, interrupted_epochs: int | None = None
):
    """The reference: an uninterrupted run of ``args`` to ``epochs``; and the same run started and left
    running until it prints the summary line of epoch ``after`` (the caller then interrupts it). Returns
    (reference, run, process).
    ``interrupted_epochs`` (e.g. 1000) gives the interrupted run a longer budget, so that it is still
    training whenever the caller's signal lands (tiny epochs take ~0.5 s); resume it with ``--epochs``
    ``epochs`` (the budget changes nothing else a run does)."""
    reference, run = tmp_path / "ref", tmp_path / "run"
    r = run_herkit("train", *args, "--epochs", str(epochs), "--out", str(reference))
    assert r.returncode == 0, r.stderr
    proc = start("train", *args, "--epochs", str(interrupted_epochs or epochs), "--out", str(run))
    wait_for_line(proc, epoch_line(after))
    return reference, run, proc


def assert_resumes_to(run: Path, reference: Path, *extra: str) -> None:
    """``herkit train --resume run`` ends with exactly the reference run's progress."""
    r = run_herkit("train", "--resume", str(run), *extra)
    assert r.returncode == 0, r.stderr
    assert rows(run) == rows(reference)


def tensor_batch(n: int = 64, seed: int = 0, in_dim: int = 5, action_dim: int = 2, n_demo: int = 0):
    """A random learner batch (normalised inputs, actions in [-1, 1], rewards in {-1, 0}); with
    ``n_demo``, its last rows are marked as demo rows."""
    import torch

    from herkit.agents.base import TensorBatch

    g = torch.Generator().manual_seed(seed)
    is_demo = None
    if n_demo:
        is_demo = torch.zeros(n, dtype=torch.bool)
        is_demo[n - n_demo :] = True
    return TensorBatch(
        inputs=torch.randn(n, in_dim, generator=g),
        next_inputs=torch.randn(n, in_dim, generator=g),
        action=torch.rand(n, action_dim, generator=g) * 2 - 1,
        reward=-torch.randint(0, 2, (n,), generator=g).float(),
        is_demo=is_demo,
    )


# A tiny FetchReach config for fast CLI tests: a few cycles, small nets, small buffer.
QUICK = (
    "--env",
    "FetchReach-v4",
    "--cycles",
    "2",
    "--batches-per-cycle",
    "5",
    "--test-rollouts",
    "2",
    "--hidden-size",
    "32",
    "--buffer-size",
    "5000",
    "--device",
    "cpu",
    "--threads",
    "1",
)


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Every test not marked integration or learning is in the fast unit tier (``-m unit``)."""
    for item in items:
        if not any(item.get_closest_marker(name) for name in ("integration", "learning")):
            item.add_marker(pytest.mark.unit)


@pytest.fixture
def spec() -> EnvSpec:
    return EnvSpec(env_id="Toy-v0", obs_dim=2, goal_dim=3, action_dim=2, max_action=1.0, horizon=5)


def toy_reward(achieved_goal: np.ndarray, desired_goal: np.ndarray, info=None) -> np.ndarray:
    """Fetch's reward: 0 if within 0.05, else -1."""
    d = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
    return -(d > 0.05).astype(np.float32)


def tagged_episodes(n: int, horizon: int, goal_dim: int = 3, obs_dim: int = 2, action_dim: int = 2):
    """Episodes whose achieved goals encode (episode, index) so samples can be traced to their origin."""
    ag = np.zeros((n, horizon + 1, goal_dim), np.float32)
    ag[:, :, 0] = np.arange(n)[:, None]
    ag[:, :, 1] = np.arange(horizon + 1)[None, :]
    ag[:, :, 2] = 1000.0  # real desired goals (below) never coincide with achieved ones
    obs = np.zeros((n, horizon + 1, obs_dim), np.float32)
    obs[:, :, 0] = np.arange(n)[:, None]
    obs[:, :, 1] = np.arange(horizon + 1)[None, :]
    dg = np.full((n, horizon, goal_dim), -7.0, np.float32)
    action = np.zeros((n, horizon, action_dim), np.float32)
    action[:, :, 0] = np.arange(horizon)[None, :]
    return {"obs": obs, "achieved_goal": ag, "desired_goal": dg, "action": action}


@pytest.fixture(autouse=True)
def _restore_denormals():
    """Trainer turns on flush-to-zero for speed (process-wide); keep it from leaking between tests."""
    yield
    import torch

    torch.set_flush_denormal(False)
