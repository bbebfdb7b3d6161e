"""The small pieces every run relies on: progress.csv, TensorBoard, the console line, timers, the
evaluation interval, and which modules stay light to import."""

import math
import subprocess
import sys
import time

import pytest

from herkit.core.timing import Timers
from herkit.lab.evaluate import wilson_interval
from herkit.runtime.logger import TensorBoard, read_progress, summary_line, write_progress


def test_progress_csv_round_trip_keeps_columns_order_and_missing_values(tmp_path):
    rows = [
        {"epoch": 1, "env_steps": 100, "test/success_rate": 0.25, "loss/critic": float("nan"), "demo/bc_loss": 3.5},
        {"epoch": 2, "env_steps": 200, "test/success_rate": 0.125, "loss/critic": 0.1},
    ]
    path = tmp_path / "progress.csv"
    write_progress(path, rows)
    header = path.read_text().splitlines()[0].split(",")
    assert header[:3] == ["epoch", "env_steps", "updates"] and header[-1] == "demo/bc_loss"  # extras last, sorted
    back = read_progress(path)
    assert back[0]["test/success_rate"] == 0.25 and back[1]["env_steps"] == 200.0
    assert math.isnan(back[0]["loss/critic"]) and math.isnan(back[1]["demo/bc_loss"])  # nan, and absent
    assert math.isnan(back[0]["updates"])  # a standard column no row had


@pytest.mark.parametrize("uid", [0, 9])  # 9: the resumed writer's counter, 10, sorts before 9 by name
def test_tensorboard_writes_finite_scalars_by_epoch_and_purges_on_resume(tmp_path, monkeypatch, uid):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.summary.writer import event_file_writer

    monkeypatch.setattr(event_file_writer, "_global_uid", event_file_writer.AtomicCounter(uid))
    tb = TensorBoard(tmp_path, purge_step=None)
    for epoch in (1, 2, 3):
        tb.log({"epoch": epoch, "test/success_rate": epoch / 10, "loss/critic": float("nan")})
    tb.close()
    resumed = TensorBoard(tmp_path, purge_step=3)  # resumed after epoch 2: epoch 3 is written again
    resumed.log({"epoch": 3, "test/success_rate": 0.9})
    resumed.close()
    events = EventAccumulator(str(tmp_path))
    events.Reload()
    assert "loss/critic" not in events.Tags()["scalars"]  # non-finite values are skipped
    values = [(e.step, round(e.value, 6)) for e in events.Scalars("test/success_rate")]
    assert values == [(1, 0.1), (2, 0.2), (3, 0.9)]
    TensorBoard(None, None).log({"epoch": 1, "x": 1.0})  # other ranks: no writer, no error


def test_summary_line_shows_the_epoch_numbers():
    row = {"epoch": 3, "env_steps": 60000, "test/success_rate": 0.925, "train/success_rate": 0.5,
           "loss/critic": 0.01234, "q/mean": -4.5, "epoch_s": 27.25}  # fmt: skip
    line = summary_line(row, 30)
    assert line.startswith("epoch  3/30 | steps    60,000 | test 0.925 | train 0.500")
    assert "critic 0.0123" in line and "Q  -4.500" in line and line.endswith("27.2 s")


def test_timers_add_up_named_blocks_and_pop_resets():
    timers = Timers()
    for _ in range(2):
        with timers("env"):
            time.sleep(0.01)
    with pytest.raises(ValueError), timers("learner"):
        raise ValueError  # a block that raises still counts
    totals = timers.pop()
    assert set(totals) == {"env", "learner"} and 0.02 <= totals["env"] < 10  # the upper bound: a stalled worker
    assert timers.pop() == {}


@pytest.mark.parametrize(
    "k, n, low, high",
    [
        (0, 10, 0.0, 0.2775),  # Wilson: sensible at 0, unlike Wald's [0, 0]
        (10, 10, 0.7225, 1.0),
        (5, 10, 0.2366, 0.7634),
        (81, 100, 0.7222, 0.8749),  # by hand: centre 0.7985, half-width 0.0763
    ],
)
def test_wilson_interval_known_values(k, n, low, high):
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(low, abs=1e-4) and hi == pytest.approx(high, abs=1e-4)
    assert all(math.isnan(x) for x in wilson_interval(0, 0))


@pytest.mark.parametrize(
    "module",
    ["herkit.core.config", "herkit.data.her", "herkit.core.spec", "herkit.data.replay", "herkit.runtime.logger"],  # noqa: E501
)
def test_light_modules_do_not_import_torch_or_gymnasium(module):
    code = f"import sys, {module}; print(sorted(m for m in ('torch', 'gymnasium') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_an_epoch_row_holds_every_learners_metrics_and_the_algorithms_own():
    from herkit.runtime.progress import EpochAccumulator, Progress, epoch_row

    acc = EpochAccumulator()
    for value in (1.0, 3.0):
        acc.add({"loss/critic": value, "q/mean": -value, "ent/alpha": value / 10, "train/success_rate": 0.5})
    progress = Progress(epoch=2, env_steps=400, wall_s=12.3456)
    row = epoch_row(progress, acc, 6.0, 0.25, -40.0, {"updates": 10, "buffer/episodes": 8, "demos/recorded": 3},
                    ["ent/alpha", "ent/entropy", "demo/bc_loss"])  # fmt: skip
    assert (row["epoch"], row["env_steps"], row["updates"], row["wall_s"]) == (2, 400, 10, 12.346)
    assert (row["loss/critic"], row["q/mean"], row["ent/alpha"]) == (2.0, -2.0, 0.2)
    assert math.isnan(row["loss/actor"]) and "ent/entropy" not in row  # never logged: NaN for every learner's
    assert math.isnan(row["demo/bc_loss"])  # the demo columns stay in a demo run's rows, NaN if not logged
    assert row["demos/recorded"] == 3 and list(row)[-1] == "demos/recorded"
