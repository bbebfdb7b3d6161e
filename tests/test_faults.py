"""The fault matrix (docs/reliability.md): kill -9 at twenty deterministic points, full and read-only
disks, corrupted files, dying workers and ranks, bad env data, two processes on one run. Each row
says what was done and asserts what herkit did and that nothing was lost: a resumed run equals the
uninterrupted one bit for bit (progress.csv and every checkpoint tensor, herkit.lab.bitwise).

Faults are injected at named points in the code (herkit.core.faults: ``HERKIT_FAULT=POINT@N[:ACTION]``),
so every kill lands where it says, on every machine, not after a sleep that may or may not reach it.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from herkit.lab.bitwise import compare
from herkit.runtime import checkpoint
from herkit.runtime.policies import load_policy
from tests.conftest import herkit_cmd, run_herkit, start, wait_for_line

pytestmark = pytest.mark.integration

# A 4-epoch FetchReach run: 2 cycles of 3 updates, 3 test episodes an epoch (two rounds of 2 envs).
TINY = ("--env", "FetchReach-v4", "--cycles", "2", "--batches-per-cycle", "3", "--test-rollouts", "3",
        "--hidden-size", "16", "--buffer-size", "2000", "--device", "cpu", "--threads", "1", "--seed", "4",
        "--epochs", "4")  # fmt: skip
EASY_POINT = ("--env", "tests.goal_envs:PointGoal-v0", "--env-kwargs", '{"distance_threshold": 5.0}',
              "--no-clip-return")  # every episode succeeds: demos to record  # fmt: skip
SETUPS = {  # the uninterrupted runs the faulted ones are compared with
    "plain": TINY,
    "overlap": (*TINY, "--workers", "2", "--overlap-rollouts", "--rollout-processes", "1"),
    "processes": (*TINY, "--workers", "2", "--processes", "2"),
    "demos": (*TINY, *EASY_POINT, "--record-demos"),
}
# (row, fault, setup): each kill lands on the N-th pass of the point in the faulted process.
KILLS = [
    ("inside the first checkpoint write", "checkpoint.tmp@1", "plain"),
    ("inside a later checkpoint write", "checkpoint.tmp@5", "plain"),
    ("latest.pt moved to latest.prev.pt, the new one not in place", "checkpoint.rotated@3", "plain"),
    ("the new latest.pt in place, the manifest not updated", "checkpoint.replaced@3", "plain"),
    ("inside the first buffer snapshot write", "buffer.tmp@1", "plain"),
    ("inside a later buffer snapshot write", "buffer.tmp@3", "plain"),
    ("between latest.pt and best.pt", "checkpoint.latest@1", "plain"),
    ("between latest.pt and best.pt, epoch 3", "checkpoint.latest@3", "plain"),
    ("between the checkpoint and progress.csv", "epoch.checkpointed@1", "plain"),
    ("between the checkpoint and progress.csv, epoch 3", "epoch.checkpointed@3", "plain"),
    ("a cycle's episodes collected, not stored", "cycle.collected@3", "plain"),
    ("between two updates of epoch 1", "cycle.update@4", "plain"),
    ("between two updates of epoch 4", "cycle.update@22", "plain"),
    ("during an epoch's test episodes", "test.round@2", "plain"),
    ("during demo recording (--record-demos)", "demos.saving@2", "demos"),
    ("inside the checkpoint write, demos recorded", "checkpoint.replaced@4", "demos"),
    ("--overlap-rollouts, between two updates", "cycle.update@9", "overlap"),
    ("--overlap-rollouts, inside the checkpoint write", "checkpoint.replaced@3", "overlap"),
    ("--processes 2, rank 1 between two updates", "cycle.update@9", "processes"),
]


@pytest.fixture(scope="module")
def references(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("references")
    made = {}
    for name, args in SETUPS.items():
        r = run_herkit("train", *args, "--out", str(base / name))
        assert r.returncode == 0, r.stderr
        made[name] = base / name
    return made


def faulted(args: tuple[str, ...], fault: str, out: Path, rank: int | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "HERKIT_FAULT": fault}
    if rank is not None:
        env["HERKIT_FAULT_RANK"] = str(rank)
    return subprocess.run(herkit_cmd("train", *args, "--out", str(out)), env=env, capture_output=True, text=True,
                          timeout=300)  # fmt: skip


def assert_resumes_exactly(run: Path, reference: Path, *extra: str) -> subprocess.CompletedProcess:
    r = run_herkit("train", "--resume", str(run), *extra)
    assert r.returncode == 0, r.stderr
    problems = compare(reference, run)
    assert not problems, problems
    return r


@pytest.mark.parametrize("what, fault, setup", KILLS, ids=[k[1] + "-" + k[2] for k in KILLS])
def test_kill_9_then_resume_equals_the_uninterrupted_run(tmp_path, references, what, fault, setup):
    run = tmp_path / "run"
    rank = 1 if setup == "processes" else None
    r = faulted(SETUPS[setup], fault, run, rank)
    if setup == "processes":  # rank 1 died; rank 0 must not hang: the run ends with a failure
        assert r.returncode != 0 and "exited with status" in r.stderr, r.stderr
    else:
        assert r.returncode == -signal.SIGKILL, (r.returncode, r.stderr[-2000:])
    assert_resumes_exactly(run, references[setup])


def test_kill_9_inside_a_sweep_and_the_sweep_resumes(tmp_path, references):
    spec = tmp_path / "spec.toml"
    settings = dict(zip(TINY[::2], TINY[1::2], strict=True))
    lines = [f"{k[2:].replace('-', '_')} = {json.dumps(v) if not v.replace('.', '').isdigit() else v}"
             for k, v in settings.items() if k not in ("--env", "--seed")]  # fmt: skip
    spec.write_text(
        f'[sweep]\nenvs = ["FetchReach-v4"]\nseeds = [4]\njobs = 1\nout = "{tmp_path / "sweep"}"\n'
        "[defaults]\n" + "\n".join(lines) + '\n[variants.td3]\nalgo = "td3"\n'
    )
    env = {**os.environ, "HERKIT_FAULT": "cycle.update@10"}
    first = subprocess.run(herkit_cmd("sweep", str(spec)), env=env, capture_output=True, text=True, timeout=300)
    assert first.returncode != 0  # the run was killed: the sweep says so and exits non-zero
    again = run_herkit("sweep", str(spec))
    assert again.returncode == 0, again.stdout + again.stderr
    assert not compare(references["plain"], tmp_path / "sweep" / "FetchReach-v4" / "td3" / "s4")


# ----------------------------------------------------------------------------------- full and read-only disks
@pytest.mark.parametrize(
    "fault, advice",
    [("checkpoint.tmp@3:enospc", "free some space"), ("buffer.tmp@2:enospc", "free some space"),
     ("checkpoint.tmp@3:erofs", "make it writable")],
)  # fmt: skip
def test_a_failed_write_is_one_line_exit_1_the_last_checkpoint_intact_and_resume_works(tmp_path, references,
                                                                                         fault, advice):  # fmt: skip
    run = tmp_path / "run"
    r = faulted(TINY, fault, run)
    assert r.returncode == 1, r.stderr
    error = [line for line in r.stderr.splitlines() if line.startswith("herkit: error:")]
    assert len(error) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "cannot write" in error[0] and str(run / "checkpoints") in error[0] and advice in error[0]
    assert f"herkit train --resume {run}" in error[0]
    assert load_policy(run, which="latest").env_id == "FetchReach-v4"  # the last good checkpoint loads
    assert_resumes_exactly(run, references["plain"])


def test_a_real_full_disk(tmp_path, references):
    """An 8 MB tmpfs filled up to a few hundred KB: the run stops at the checkpoint that does not fit."""
    mount = tmp_path / "disk"
    mount.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=8m", "tmpfs", str(mount)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        filler = mount / "filler"
        free = shutil.disk_usage(mount).free
        filler.write_bytes(b"\0" * (free - 400_000))  # room for epoch 1, not for much more
        run = mount / "run"
        r = faulted(TINY, "none", run)
        assert r.returncode == 1 and "No space left on device" in r.stderr and "Traceback" not in r.stderr, r.stderr
        filler.unlink()
        assert_resumes_exactly(run, references["plain"])
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True)


# ------------------------------------------------------------------------------------------------ corruption
def flip_byte(path: Path, at: float = 0.5) -> None:
    data = bytearray(path.read_bytes())
    data[int(len(data) * at)] ^= 0xFF
    path.write_bytes(bytes(data))


def two_epochs(tmp_path: Path, *extra: str) -> Path:
    run = tmp_path / "run"
    r = run_herkit("train", *TINY, "--epochs", "2", *extra, "--out", str(run))
    assert r.returncode == 0, r.stderr
    return run


@pytest.mark.parametrize("target", ["latest.pt", "buffer", "manifest.json"])
def test_a_flipped_byte_in_a_checkpoint_file_is_detected_and_the_previous_state_used_once(tmp_path, references,
                                                                                           target):  # fmt: skip
    run = two_epochs(tmp_path)
    ckpt = run / "checkpoints"
    path = next(ckpt.glob("buffer-e0002-*.npz")) if target == "buffer" else ckpt / target
    flip_byte(path, 0.6 if target != "manifest.json" else 0.3)
    r = run_herkit("train", "--resume", str(run), "--epochs", "4")
    assert r.returncode == 0, r.stderr
    warnings = [line for line in r.stderr.splitlines() if "warning" in line]
    if target == "manifest.json":
        assert len(warnings) == 1 and "manifest.json is corrupt" in warnings[0], r.stderr
    else:
        assert len(warnings) == 1 and "using the previous checkpoint" in warnings[0], r.stderr  # said once
    assert "resuming" in r.stdout and ("after epoch 1" in r.stdout or target == "manifest.json"), r.stdout
    assert not compare(references["plain"], run)


def test_a_flipped_byte_in_progress_csv_is_rewritten_from_the_checkpoint(tmp_path, references):
    run = two_epochs(tmp_path)
    text = (run / "progress.csv").read_text()
    (run / "progress.csv").write_text(text.replace(",0.", ",9.", 1))
    assert_resumes_exactly(run, references["plain"], "--epochs", "4")


def test_a_flipped_byte_in_a_demo_set_is_one_line_error(tmp_path):
    teacher = tmp_path / "teacher"
    r = run_herkit("train", *TINY, *EASY_POINT, "--epochs", "1", "--record-demos", "--out", str(teacher))
    assert r.returncode == 0, r.stderr
    data = max((teacher / "demos").rglob("*.hdf5"), key=lambda p: p.stat().st_size)
    flip_byte(data, 0.7)
    r = run_herkit("train", *TINY, *EASY_POINT, "--epochs", "1", "--demos", str(teacher / "demos"),
                   "--out", str(tmp_path / "student"))  # fmt: skip
    assert r.returncode == 2 and "does not match its checksum" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "student" / "checkpoints").exists()


# ----------------------------------------------------------------------------------------------- dying workers
@pytest.mark.parametrize(
    "fault, extra, said",
    [("env.step@30:segv", ("--rollout-processes", "1"), "killed by signal SIGSEGV"),
     ("env.step@30:kill", ("--rollout-processes", "1"), "killed by signal SIGKILL"),
     ("env.step@30:raise", (), "step() raised RuntimeError: injected fault"),
     ("env.step@30:raise", ("--rollout-processes", "1"), "step() raised RuntimeError: injected fault")],
    ids=["worker-segfault", "worker-killed", "env-raises", "env-raises-in-worker"],
)  # fmt: skip
def test_a_dying_worker_or_env_checkpoints_at_the_last_cycle_boundary_and_resume_is_exact(
    tmp_path, references, fault, extra, said
):
    run = tmp_path / "run"
    r = faulted((*TINY, *extra), fault, run)
    assert r.returncode == 1 and said in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert "checkpoint written at epoch 1 cycle 0" in r.stderr and "--resume" in r.stderr
    if "raise" in fault:
        assert "FetchReach-v4 (env " in r.stderr and "episode seed" in r.stderr  # which env and seed
    assert_resumes_exactly(run, references["plain"])


# ---------------------------------------------------------------------------------------------- bad env data
@pytest.mark.parametrize(
    "fault, said",
    [("nan_obs", "observation['observation'] holds NaN or inf"), ("inf_goal", "observation['achieved_goal'] holds"),
     ("shape", "observation['observation'] has shape (3,), not (2,)"), ("reward", "must agree")],
)  # fmt: skip
def test_bad_env_data_is_one_line_naming_env_step_and_key_and_never_reaches_the_buffer(tmp_path, fault, said):
    run = tmp_path / "run"
    env = ("--env", "tests.goal_envs:FaultyPoint-v0", "--env-kwargs", json.dumps({"fault": fault, "at": 5}))
    r = run_herkit("train", *TINY, *env, "--workers", "1", "--out", str(run))
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    error = next(line for line in r.stderr.splitlines() if line.startswith("herkit: error:"))
    assert "tests.goal_envs:FaultyPoint-v0 (env 0, episode seed" in error and "at step 5" in error, error
    assert said in error, error
    state = checkpoint.load(run / "checkpoints" / "latest.pt")
    arrays = checkpoint.load_arrays(run / "checkpoints" / state["buffer"]["file"])
    assert all(np.isfinite(a).all() for a in arrays.values() if a.dtype.kind == "f")  # nothing non-finite kept
    assert int(state["buffer"]["episodes"]) == 2  # the first cycle's; the one that met the fault stored nothing


# ---------------------------------------------------------------------------------- two processes on one run
def snapshot(run: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(run)): (p.stat().st_mtime_ns, p.stat().st_size) for p in run.rglob("*") if p.is_file()}


def wait_until_stopped(pids: list[int], timeout: float = 10) -> None:
    """Until every process in ``pids`` is in state T (stopped), as /proc/PID/stat says."""
    deadline = time.monotonic() + timeout
    for pid in pids:
        while Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "T":
            assert time.monotonic() < deadline, f"pid {pid} did not stop within {timeout} s"
            time.sleep(0.01)


@pytest.mark.parametrize("first", ["resume", "sweep"])
def test_a_second_process_on_a_run_is_refused_and_writes_nothing(tmp_path, first):
    run = tmp_path / "run"
    assert run_herkit("train", *TINY, "--epochs", "1", "--out", str(run)).returncode == 0
    if first == "resume":
        holder = start("train", "--resume", str(run), "--epochs", "1000")
    else:
        spec = tmp_path / "spec.toml"
        spec.write_text(
            f'[sweep]\nenvs = ["FetchReach-v4"]\nseeds = [4]\nout = "{tmp_path / "sweep"}"\n'
            "[defaults]\nepochs = 1000\ncycles = 2\nbatches_per_cycle = 3\nthreads = 1\n[variants.a]\n"
        )
        holder = start("sweep", str(spec))
        run = tmp_path / "sweep" / "FetchReach-v4" / "a" / "s4"
    children = [holder.pid]
    try:
        # any epoch past the first, in the run's summary line or the sweep's status line (a poll, once a
        # second, which may skip epoch 2); of 1000 tiny epochs, so the holder is still training (and
        # holding its lock) when it is stopped below
        wait_for_line(holder, re.compile(r"\bepoch +(?:[2-9]|[1-9]\d+)/1000\b"), timeout=180)
        pgrep = subprocess.run(["pgrep", "-P", str(holder.pid)], capture_output=True, text=True).stdout
        children = [holder.pid] + [int(p) for p in pgrep.split()]
        for pid in children:
            os.kill(pid, signal.SIGSTOP)  # the holder keeps its lock but writes nothing meanwhile
        wait_until_stopped(children)  # SIGSTOP returns before the process has stopped: a write may finish
        before = snapshot(run)
        second = run_herkit("train", "--resume", str(run))
        assert second.returncode == 2 and "herkit: error:" in second.stderr and "Traceback" not in second.stderr
        assert "is being trained by pid" in second.stderr, second.stderr
        assert snapshot(run) == before  # nothing written by the refused process
    finally:
        for pid in children:
            os.kill(pid, signal.SIGCONT)
        holder.send_signal(signal.SIGINT)
        holder.wait(timeout=120)


def test_every_fault_point_in_the_code_is_in_the_matrix():
    from herkit.core.faults import POINTS

    used = {k[1].split("@")[0] for k in KILLS} | {"env.step"}
    assert set(POINTS) == used, set(POINTS) ^ used
    src = Path(__file__).resolve().parents[1] / "src" / "herkit"
    text = "".join(p.read_text() for p in src.rglob("*.py"))
    for name in POINTS:
        assert f'faults.point("{name}")' in text or f'fault="{name}"' in text, name


def test_the_fault_hook_is_off_without_its_variable_and_fires_on_the_nth_pass(monkeypatch):
    from herkit.core import faults

    monkeypatch.delenv("HERKIT_FAULT", raising=False)
    faults.point("cycle.update")  # nothing
    monkeypatch.setenv("HERKIT_FAULT", "cycle.update@3:raise")
    faults._hits.clear()
    faults.point("cycle.update")
    faults.point("test.round")
    faults.point("cycle.update")
    with pytest.raises(RuntimeError, match="injected fault at cycle.update"):
        faults.point("cycle.update")
    faults.point("cycle.update")  # once only
