"""The run directory's lock: one process trains into a run at a time, and a dead holder frees it."""

import os
import signal
import subprocess
import sys

import pytest

from herkit.runtime.rundir import RunDir, RunInUse


def test_a_second_holder_is_refused_and_the_lock_is_free_again_after_the_first(tmp_path):
    run = RunDir(tmp_path / "run")
    with run.lock():
        with pytest.raises(RunInUse, match=rf"is being trained by pid {os.getpid()} on "):
            with run.lock():
                pass
    with run.lock():  # released on exit: taken again
        pass


def test_a_killed_holder_leaves_no_stale_lock(tmp_path):
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from pathlib import Path; from herkit.runtime.rundir import RunDir\n"
         "with RunDir(Path(sys.argv[1])).lock():\n    print('held', flush=True); time.sleep(60)", str(tmp_path)],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        with pytest.raises(RunInUse, match=rf"pid {holder.pid} on "):
            with RunDir(tmp_path).lock():
                pass
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    with RunDir(tmp_path).lock():  # the kernel dropped the dead process's lock
        pass
