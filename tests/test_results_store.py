"""scripts/results_store.py restore: a fresh machine gets back the finished runs that git keeps."""

import json
import tarfile
from pathlib import Path

import pytest

from herkit.lab import store
from herkit.lab.results import finished_since


def kept_run(
    root: Path, rel: str, epochs: int, target: int, demos: bytes | None = None, stop_at_success: float | None = None
) -> Path:
    run = root / rel
    run.mkdir(parents=True)
    rows = "".join(f"{e},{0.1 * e}\n" for e in range(1, epochs + 1))
    (run / "progress.csv").write_text("epoch,test/success_rate\n" + rows)
    train = {"epochs": target, "stop_at_success": stop_at_success}
    (run / "config.json").write_text(json.dumps({"config": {"train": train}}))
    (run / "sweep_run.json").write_text('{"variant": "v", "env_id": "E", "seed": 1}')
    if demos is not None:
        (run / "demos").mkdir()
        (run / "demos" / "main_data.hdf5").write_bytes(demos)
        with tarfile.open(run / "demos.tar.xz", "w:xz") as tar:
            tar.add(run / "demos", arcname="demos")
        (run / "demos" / "main_data.hdf5").unlink()
        (run / "demos").rmdir()
    return run


def test_restore_brings_back_finished_runs_with_their_demos_and_skips_the_rest(tmp_path):
    results, sweep = tmp_path / "results", tmp_path / "sweep"
    kept_run(results, "E/teacher/s1", epochs=50, target=50, demos=b"demo bytes")
    kept_run(results, "E/student/s1", epochs=10, target=20)  # interrupted: its checkpoint is not in git
    kept_run(results, "E/other/s1", epochs=5, target=5)
    (sweep / "E/other/s1").mkdir(parents=True)
    (sweep / "E/other/s1/progress.csv").write_text("mine\n")  # a run directory already here

    store.restore(results, sweep)

    teacher = sweep / "E/teacher/s1"
    assert (teacher / "progress.csv").read_text() == (results / "E/teacher/s1/progress.csv").read_text()
    assert (teacher / "demos" / "main_data.hdf5").read_bytes() == b"demo bytes"
    assert json.loads((teacher / "sweep_run.json").read_text())["variant"] == "v"
    assert (teacher / "config.json").read_text() == (results / "E/teacher/s1/config.json").read_text()
    assert finished_since(teacher) and (teacher / "progress.csv").is_file()
    assert not (sweep / "E/student/s1").exists()
    assert (sweep / "E/other/s1/progress.csv").read_text() == "mine\n"


def test_a_run_that_stopped_at_its_success_level_is_restored_and_counts_as_done(tmp_path):
    """The time-to-solve protocol's runs stop at 0.9, long before their 30 epochs: restored, or a fresh
    machine would train every solved run again."""
    from herkit.lab.sweep import SweepRun

    results, sweep = tmp_path / "results", tmp_path / "sweep"
    kept_run(results, "E/solved/s1", epochs=9, target=30, stop_at_success=0.9)  # its last row: 0.9
    kept_run(results, "E/short/s1", epochs=8, target=30, stop_at_success=0.9)  # stopped at 0.8: interrupted
    store.restore(results, sweep)
    assert (sweep / "E/solved/s1/progress.csv").is_file() and not (sweep / "E/short/s1").exists()
    run = SweepRun(
        env_id="E", variant="solved", seed=1, out=sweep / "E/solved/s1", settings={}, target=30, stop_at_success=0.9
    )
    assert run.finished()


def test_a_restored_teacher_counts_as_done_for_the_sweep(tmp_path):
    from herkit.lab.sweep import SweepRun

    kept_run(tmp_path / "results", "E/teacher/s1", epochs=50, target=50)
    store.restore(tmp_path / "results", tmp_path / "sweep")
    run = SweepRun(env_id="E", variant="teacher", seed=1, out=tmp_path / "sweep/E/teacher/s1", settings={}, target=50)
    assert run.finished() and run.epochs_done() == 50


def test_restore_brings_back_the_exported_policy_and_the_sweep_records_from_it(tmp_path, monkeypatch):
    from herkit.lab import sweep
    from herkit.lab.sweep import SweepRun

    results, out = tmp_path / "results", tmp_path / "sweep"
    kept = kept_run(results, "E/teacher/s1", epochs=50, target=50)
    (kept / "policy.pt").write_bytes(b"exported")
    store.restore(results, out)
    teacher_dir = out / "E/teacher/s1"
    assert (teacher_dir / "policy.pt").read_bytes() == b"exported"

    commands = []
    monkeypatch.setattr(sweep.subprocess, "run", lambda cmd, **kw: commands.append(cmd) or Completed(0))
    teacher = SweepRun("E", "teacher", 1, teacher_dir, {}, target=50)

    def record(which):
        dataset = str(tmp_path / f"student-{which}" / f"demos-{which}-5")
        student = SweepRun("E", "student", 1, tmp_path / "student", {"dataset": dataset}, target=20, teacher=teacher)
        student.record = (5, which)
        before = len(commands)
        assert sweep._record_demos(student, None) is None
        assert len(commands) == before + 1  # one record command a call
        return commands[-1]

    cmd = record("latest")  # no checkpoint (not in git): the restored export of the latest one
    assert cmd[cmd.index("record") + 1] == str(teacher_dir / "policy.pt")
    cmd = record("best")  # the export is of latest, not of best: the run dir, whose error says what is missing
    assert cmd[cmd.index("record") + 1] == str(teacher_dir) and cmd[cmd.index("--checkpoint") + 1] == "best"
    (teacher_dir / "checkpoints").mkdir()
    (teacher_dir / "checkpoints" / "latest.pt").write_bytes(b"")
    cmd = record("latest")  # a teacher with its checkpoint records from it, as before
    assert cmd[cmd.index("record") + 1] == str(teacher_dir) and cmd[cmd.index("--checkpoint") + 1] == "latest"


class Completed:
    def __init__(self, returncode: int) -> None:
        self.returncode = returncode


def test_collect_of_one_run_merges_its_sweep_status_and_keeps_the_other_runs(tmp_path):
    sweep, results = tmp_path / "sweep", tmp_path / "results"
    kept_run(sweep, "E/teacher/s2", epochs=3, target=3)
    kept_run(sweep, "E/student/s2", epochs=2, target=3)
    status = {"spec": "x.toml", "runs": {"E/teacher/s2": {"state": "done"}, "E/student/s2": {"state": "running"}}}
    (sweep / "sweep.json").write_text(json.dumps(status))
    results.mkdir()
    earlier = {"spec": "x.toml", "runs": {"E/teacher/s1": {"state": "done"}, "E/teacher/s2": {"state": "queued"}}}
    (results / "sweep.json").write_text(json.dumps(earlier))

    store.collect(sweep, results, demos=False, keys=["E/teacher/s2"])

    assert (results / "E/teacher/s2/progress.csv").read_text() == (sweep / "E/teacher/s2/progress.csv").read_text()
    assert not (results / "E/student/s2").exists()
    merged = json.loads((results / "sweep.json").read_text())["runs"]
    assert merged == {"E/teacher/s1": {"state": "done"}, "E/teacher/s2": {"state": "done"}}


def test_collect_names_a_run_that_is_not_there(tmp_path):
    kept_run(tmp_path / "sweep", "E/teacher/s1", epochs=1, target=1)
    with pytest.raises(SystemExit, match="E/teacher/s9"):
        store.collect(tmp_path / "sweep", tmp_path / "results", demos=False, keys=["E/teacher/s9"])


def test_collect_marks_done_a_run_the_sweep_left_interrupted_once_it_has_all_its_epochs(tmp_path):
    sweep, results = tmp_path / "sweep", tmp_path / "results"
    kept_run(sweep, "E/student/s1", epochs=20, target=20)  # resumed with herkit train --resume, outside the sweep
    kept_run(sweep, "E/student/s2", epochs=7, target=20)  # really stopped
    kept_run(sweep, "E/student/s3", epochs=20, target=20)  # finished, but not collected this time
    stale = {"state": "interrupted", "message": "checkpointed; run the sweep again to resume", "seed": 1}
    (sweep / "sweep.json").write_text(json.dumps({"spec": "x.toml", "runs": {"E/student/s2": {**stale, "seed": 2}}}))
    results.mkdir()
    earlier = {"E/student/s1": stale, "E/student/s3": {**stale, "seed": 3}}
    (results / "sweep.json").write_text(json.dumps({"spec": "x.toml", "runs": earlier}))

    store.collect(sweep, results, demos=False, keys=["E/student/s1", "E/student/s2"])

    runs = json.loads((results / "sweep.json").read_text())["runs"]
    assert runs["E/student/s1"] == {"state": "done", "message": "finished outside the sweep (20 epochs)", "seed": 1}
    assert runs["E/student/s2"] == {**stale, "seed": 2}
    assert runs["E/student/s3"] == {**stale, "seed": 3}


def test_a_run_counts_as_stopped_at_its_level_by_its_last_row_and_an_empty_log_has_no_epochs(tmp_path):
    from herkit.lab.results import epochs_of

    went_back = kept_run(tmp_path, "E/dipped/s1", epochs=2, target=30, stop_at_success=0.9)
    (went_back / "progress.csv").write_text("epoch,test/success_rate\n1,0.95\n2,0.5\n")  # resumed past its solve?
    assert not finished_since(went_back)  # as SweepRun.finished: the run stops at the epoch that reached it
    empty = kept_run(tmp_path, "E/empty/s1", epochs=0, target=3)
    (empty / "progress.csv").write_text("")
    assert epochs_of(empty) == (0, 3) and not finished_since(empty)
