"""Sweeps, figures, reports and videos."""

import json
import math
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from herkit.cli import main
from herkit.core.config import AUTO
from herkit.data import demos
from herkit.lab import results, sweep
from tests.conftest import QUICK, herkit_cmd, run_herkit


def fake_run(root, env, algo, seed, success, demos=None, wall=10.0):
    run = root / f"{env}-{algo}-{seed}{'-demos' if demos else ''}"
    run.mkdir(parents=True)
    config = {"env": {"env_id": env}, "agent": {"algo": algo}, "train": {"seed": seed}, "demos": {"demos": demos}}
    (run / "config.json").write_text(json.dumps({"config": config}))
    lines = ["epoch,env_steps,wall_s,test/success_rate,loss/critic"]
    for i, s in enumerate(success, 1):
        lines.append(f"{i},{i * 1000},{i * wall},{s},0.1")
    (run / "progress.csv").write_text("\n".join(lines) + "\n")
    return run


def test_curves_and_report_numbers_exactly(tmp_path):
    fake_run(tmp_path, "FetchPush-v4", "td3", 1, [0.2, 0.6, 1.0])
    fake_run(tmp_path, "FetchPush-v4", "td3", 2, [0.0, 0.4, 0.8])
    fake_run(tmp_path, "FetchPush-v4", "ddpg", 1, [0.1, 0.2, 0.3], wall=20.0)
    runs = results.find_runs([tmp_path])
    data = results.curves(runs)
    td3 = data["FetchPush-v4"]["TD3+HER (1 worker)"]
    assert td3.seeds == 2 and td3.x == [1.0, 2.0, 3.0]
    assert np.allclose(td3.center, [0.1, 0.5, 0.9])
    half = 12.706 * 0.1 * math.sqrt(2) / math.sqrt(2)  # t(0.975, 1) * sd / sqrt(n), sd = 0.1414
    # the t-interval (half-width 1.27 with 2 seeds) is clipped to what a rate can be
    assert np.allclose(td3.high, np.minimum(1.0, np.asarray(td3.center) + half))
    assert np.allclose(td3.low, np.maximum(0.0, np.asarray(td3.center) - half)) and td3.low == [0.0, 0.0, 0.0]
    loss = results.curves(runs, metric="loss/critic")["FetchPush-v4"]["TD3+HER (1 worker)"]
    assert np.allclose(loss.low, 0.1) and np.allclose(loss.high, 0.1)  # no spread, nothing clipped
    iqr = results.curves(runs, band="iqr")["FetchPush-v4"]["TD3+HER (1 worker)"]
    assert np.allclose(iqr.center, [0.1, 0.5, 0.9]) and np.allclose(iqr.low, [0.05, 0.45, 0.85])
    rows = {r.variant: r for r in results.report(runs)}
    t = rows["TD3+HER (1 worker)"]
    assert t.seeds == 2 and t.final_success == pytest.approx(0.9)
    assert t.final_ci_low == 0.0 and t.final_ci_high == 1.0  # 0.9 -+ 1.27, clipped to [0, 1]
    assert (t.first_epoch_50, t.first_epoch_90) == (2, 3)
    assert t.auc == pytest.approx(0.5) and t.wall_s == 30.0 and t.env_steps == 3000
    d = rows["DDPG+HER (1 worker)"]
    assert (d.first_epoch_50, d.first_epoch_90, d.wall_s) == (None, None, 60.0)
    md = results.report_markdown(results.report(runs))
    assert (
        "| TD3+HER (1 worker) | 2 | 0.900 [" in md and "| DDPG+HER (1 worker) | 1 | 0.300 | - | - | 0.200 | 60 |" in md
    )
    assert "not in the tables" not in md
    runs_json = {
        "FetchPush-v4/td3/s1": {"state": "done", "message": ""},
        "FetchPush-v4/td3-demos/s2": {"state": "skipped", "message": "its demonstrator recorded no successes"},
    }
    (tmp_path / "sweep.json").write_text(json.dumps({"spec": "s.toml", "runs": runs_json}))
    assert results.sweep_gaps([tmp_path]) == [
        "- FetchPush-v4/td3-demos/s2: skipped (its demonstrator recorded no successes)"
    ]
    # interrupted in the summary, then resumed to its epochs outside the sweep: no longer a gap
    late = tmp_path / "FetchPush-v4" / "late" / "s1"
    late.mkdir(parents=True)
    (late / "config.json").write_text(json.dumps({"config": {"train": {"epochs": 2}}}))
    (late / "progress.csv").write_text("epoch,test/success_rate\n1,0.1\n")
    runs_json["FetchPush-v4/late/s1"] = {"state": "interrupted", "message": ""}
    (tmp_path / "sweep.json").write_text(json.dumps({"spec": "s.toml", "runs": runs_json}))
    assert results.sweep_gaps([tmp_path])[-1] == "- FetchPush-v4/late/s1: interrupted"
    (late / "progress.csv").write_text("epoch,test/success_rate\n1,0.1\n2,0.2\n")
    assert len(results.sweep_gaps([tmp_path])) == 1
    (late / "progress.csv").unlink()
    reference = tmp_path / "paper.toml"
    reference.write_text('["FetchPush-v4"]\n"TD3+HER (1 worker)" = "~0.9 at epoch 3"\n')
    assert main(["report", str(tmp_path), "-o", str(tmp_path / "r.md"), "--reference", str(reference)]) == 0
    text = (tmp_path / "r.md").read_text()
    assert "Runs of the sweep not in the tables:\n\n- FetchPush-v4/td3-demos/s2: skipped" in text
    assert "| env steps | paper |" in text and "| 3,000 | ~0.9 at epoch 3 |" in text and "| 3,000 | - |" in text


def test_plot_file_and_data(tmp_path):
    fake_run(tmp_path, "FetchPush-v4", "td3", 1, [0.2, 0.6])
    fake_run(tmp_path, "FetchPush-v4", "td3", 1, [0.1, 0.2], demos="x")
    fake_run(tmp_path, "FetchSlide-v4", "td3", 1, [0.0, 0.1])
    out = tmp_path / "fig.png"
    assert main(["plot", str(tmp_path), "-o", str(out), "--facet", "--x", "env_steps"]) == 0
    assert out.stat().st_size > 10_000
    data = results.curves(results.find_runs([tmp_path]), x="env_steps", facet=True)
    assert set(data) == {"FetchPush-v4", "FetchSlide-v4"}
    assert data["FetchPush-v4"]["TD3+HER+demos (1 worker)"].center == [0.1, 0.2]
    assert data["FetchPush-v4"]["TD3+HER (1 worker)"].x == [1000.0, 2000.0]
    loss = results.curves(results.find_runs([tmp_path / "FetchSlide-v4-td3-1"]), metric="loss/critic")
    assert loss["FetchSlide-v4"]["TD3+HER (1 worker)"].center == [0.1, 0.1]


def test_plot_per_seed_lines_and_no_band(tmp_path):
    fake_run(tmp_path, "FetchPush-v4", "td3", 1, [0.2, 0.6, 1.0])
    fake_run(tmp_path, "FetchPush-v4", "td3", 2, [0.0, 0.4, 0.8])
    fake_run(tmp_path, "FetchPush-v4", "ddpg", 1, [0.1, 0.2, 0.3])
    runs = results.find_runs([tmp_path])
    none = results.curves(runs, band="none")["FetchPush-v4"]["TD3+HER (1 worker)"]
    assert np.allclose(none.center, [0.1, 0.5, 0.9]) and none.low == none.center == none.high
    fig = results.figure(results.curves(runs, band="none"), "test/success_rate", "epoch", "none", per_seed=True)
    ax = fig.axes[0]
    lines = [(line.get_label(), list(line.get_ydata())) for line in ax.lines]
    # per variant: its mean (labelled), then each of its seeds (a one-seed variant: the mean only)
    assert lines[0] == ("DDPG+HER (1 worker) (n=1)", [0.1, 0.2, 0.3])
    assert lines[1][0] == "TD3+HER (1 worker) (n=2)" and np.allclose(lines[1][1], [0.1, 0.5, 0.9])
    assert [y for _, y in lines[2:]] == [[0.2, 0.6, 1.0], [0.0, 0.4, 0.8]]
    assert ax.lines[2].get_color() == ax.lines[1].get_color() != ax.lines[0].get_color()
    assert not ax.collections  # no band drawn
    assert "mean; thin: each seed" in ax.get_ylabel()
    banded = results.figure(results.curves(runs), "test/success_rate", "epoch", "ci").axes[0]
    assert len(banded.lines) == 2 and len(banded.collections) == 1  # the two-seed variant's band
    out = tmp_path / "fig.svg"
    assert main(["plot", str(tmp_path), "-o", str(out), "--band", "none", "--per-seed"]) == 0
    assert out.read_text().count("<svg") == 1


def test_a_variant_has_one_colour_in_every_panel_even_where_a_panel_lacks_one(tmp_path):
    fake_run(tmp_path, "FetchPush-v4", "ddpg", 1, [0.1, 0.2])
    fake_run(tmp_path, "FetchPush-v4", "td3", 1, [0.2, 0.6])
    fake_run(tmp_path, "FetchSlide-v4", "td3", 1, [0.0, 0.3])  # no DDPG here: TD3 comes first in this panel
    data = results.curves(results.find_runs([tmp_path]), facet=True)
    assert [list(data[env]) for env in data] == [["DDPG+HER (1 worker)", "TD3+HER (1 worker)"], ["TD3+HER (1 worker)"]]
    fig = results.figure(data, "test/success_rate", "epoch", "ci")
    colours = [{line.get_label(): line.get_color() for line in ax.lines} for ax in fig.axes]
    td3, ddpg = "TD3+HER (1 worker) (n=1)", "DDPG+HER (1 worker) (n=1)"
    assert colours[0][td3] == colours[1][td3] != colours[0][ddpg]


def test_plot_errors(tmp_path, capsys):
    fake_run(tmp_path, "FetchPush-v4", "td3", 1, [0.2])
    fake_run(tmp_path, "FetchSlide-v4", "td3", 1, [0.2])
    assert main(["plot", str(tmp_path), "-o", str(tmp_path / "f.png")]) == 2
    assert "runs of different envs (FetchPush-v4, FetchSlide-v4) in one plot; pass --facet" in capsys.readouterr().err
    assert main(["plot", str(tmp_path), "-o", str(tmp_path / "f.png"), "--facet", "--metric", "nope"]) == 2
    assert "no column 'nope'" in capsys.readouterr().err
    assert main(["report", str(tmp_path / "missing")]) == 2
    assert "no such run or sweep directory" in capsys.readouterr().err


@pytest.mark.integration
def test_render_frame_count_and_motion(tmp_path):
    run = tmp_path / "run"
    assert run_herkit("train", *QUICK, "--epochs", "1", "--out", str(run)).returncode == 0
    from herkit import load_policy
    from herkit.lab.render import render_episodes, write_video

    frames, outcomes = render_episodes(load_policy(run), episodes=2)
    assert len(frames) == 2 * 50 and len(outcomes) == 2
    assert frames[0].shape == (480, 480, 3) and frames[0].dtype == np.uint8
    assert not all(np.array_equal(frames[0], f) for f in frames[1:])  # the robot moves
    import imageio.v2 as imageio

    mp4 = write_video(frames, tmp_path / "v.mp4")
    assert imageio.get_reader(mp4).count_frames() == 100
    gif = write_video(frames, tmp_path / "v.gif")
    assert len(imageio.mimread(gif)) == 100


def spec_file(tmp_path, body):
    path = tmp_path / "spec.toml"
    path.write_text(body)
    return path


QUICK_DEFAULTS = """
[defaults]
cycles = 2
batches_per_cycle = 5
test_rollouts = 2
hidden_size = 32
buffer_size = 5000
device = "cpu"
epochs = 1
"""


def test_sweep_spec_errors(tmp_path):
    bad_env = spec_file(tmp_path, '[sweep]\nenvs = ["FetchNope-v4"]\n[variants.a]\nalgo = "td3"\n')
    with pytest.raises(sweep.SweepError, match="unknown env id 'FetchNope-v4'"):
        sweep.load(bad_env)
    bad_kwargs = spec_file(  # found when the spec is read, before any run starts
        tmp_path, '[sweep]\nenvs = ["FetchReach-v4"]\n[variants.a]\n[variants.b.env.kwargs]\nbogus = 1\n'
    )
    with pytest.raises(sweep.SweepError, match='cannot make FetchReach-v4 with env kwargs {"bogus": 1}'):
        sweep.load(bad_kwargs)
    bad_key = spec_file(tmp_path, '[sweep]\nenvs = ["FetchReach-v4"]\n[variants.a]\nalgoo = "td3"\n')
    with pytest.raises(sweep.SweepError, match="variant 'a': unknown config key 'algoo'"):
        sweep.load(bad_key)
    cycle = spec_file(
        tmp_path, '[sweep]\nenvs = ["FetchReach-v4"]\n[variants.a]\ndemos_from = "b"\n[variants.b]\ndemos_from = "a"\n'
    )
    with pytest.raises(sweep.SweepError, match="demo dependency cycle a -> b -> a"):
        sweep.load(cycle)
    missing = spec_file(tmp_path, '[sweep]\nenvs = ["FetchReach-v4"]\n[variants.a]\ndemos_from = "z"\n')
    with pytest.raises(sweep.SweepError, match="takes demos from unknown variant 'z'"):
        sweep.load(missing)
    two = spec_file(tmp_path, '[sweep]\nenvs = ["FetchReach-v4"]\nseeds = [1, 2]\n[variants.a]\nalgo = "td3"\n')
    assert [r.seed for r in sweep.load(two, seeds=[2]).runs] == [2]  # a sweep in parts
    with pytest.raises(sweep.SweepError, match=r"seeds \[3\] are not among the spec's seeds \[1, 2\]"):
        sweep.load(two, seeds=[3])
    chain = spec_file(
        tmp_path,
        '[sweep]\nenvs = ["FetchReach-v4"]\n[variants.t]\n[variants.u]\n[variants.s]\ndemos_from = "t"\n'
        '[variants.r]\ndemos_from = "t"\ndemos_record = 5\n',
    )
    part = sweep.load(chain, variants_only=["s"]).runs
    assert [r.variant for r in part] == ["t", "s"] and part[1].teacher is part[0]  # the teacher comes along
    assert part[0].settings["record_demos"] is True  # as in the whole spec: a later full run resumes it
    assert [r.variant for r in sweep.load(chain, variants_only=["u"]).runs] == ["u"]
    with pytest.raises(sweep.SweepError, match=r"variants \['x'\] are not among the spec's \['r', 's', 't', 'u'\]"):
        sweep.load(chain, variants_only=["x"])
    orphan = spec_file(tmp_path, '[sweep]\nenvs = ["FetchReach-v4"]\n[variants.a]\ndemos_record = 10\n')
    with pytest.raises(sweep.SweepError, match="has demos_record but no demos_from"):
        sweep.load(orphan)
    zero = spec_file(
        tmp_path, '[sweep]\nenvs = ["FetchReach-v4"]\n[variants.a]\n[variants.b]\ndemos_from = "a"\ndemos_record = 0\n'
    )
    with pytest.raises(sweep.SweepError, match="demos_record must be a number of episodes > 0"):
        sweep.load(zero)
    two_variants = '[sweep]\nenvs = ["FetchReach-v4"]\n[variants.a]\n[variants.b]\n'
    judged = spec_file(tmp_path, two_variants + '[protocol]\nin_sb3_epochs = ["b"]\n')
    assert sweep.load(judged).in_sb3_epochs == {"b"}
    assert sweep.load(spec_file(tmp_path, two_variants)).in_sb3_epochs == set()  # none judged so without it
    stranger = spec_file(tmp_path, two_variants + '[protocol]\nin_sb3_epochs = ["b", "c"]\n')
    with pytest.raises(sweep.SweepError, match=r"in_sb3_epochs names \['c'\], not among the spec's variants"):
        sweep.load(stranger)
    typo = spec_file(tmp_path, two_variants + '[protocol]\nin_sb3_epoch = ["b"]\n')
    with pytest.raises(sweep.SweepError, match=r"\[protocol\] takes only in_sb3_epochs"):
        sweep.load(typo)
    section = spec_file(tmp_path, two_variants + "[protocols]\n")
    with pytest.raises(
        sweep.SweepError, match=r"unknown section\(s\) protocols \(use sweep, defaults, variants, protocol\)"
    ):
        sweep.load(section)


@pytest.mark.integration
def test_sweep_dependencies_jobs_failures_and_resume(tmp_path):
    body = (
        '[sweep]\nenvs = ["FetchReach-v4"]\nseeds = [1, 2]\n'
        + QUICK_DEFAULTS
        + (
            '[variants.td3]\nalgo = "td3"\ncycles = 10\nbatches_per_cycle = 40\nhidden_size = 256\ntest_rollouts = 10\n'
            '[variants.td3-demos]\nalgo = "td3"\ndemos_from = "td3"\n'
            '[variants.td3-converged]\nalgo = "td3"\ndemos_from = "td3"\ndemos_record = 2\n'
            '[variants.broken]\nalgo = "td3"\ncritic_lr = 1e30\nactor_lr = 1e30\nepochs = 20\n'
        )
    )
    spec = spec_file(tmp_path, body)
    lines = []
    s = sweep.load(spec, tmp_path / "out", jobs=2, log=lines.append)
    assert len(s.runs) == 8
    bad = sweep.run(s, poll_s=0.2)
    state = {r.name: r for r in s.runs}
    assert bad == 2  # the two broken runs
    assert all(state[f"FetchReach-v4/broken/s{k}"].state == "failed" for k in (1, 2))
    assert "non-finite" in state["FetchReach-v4/broken/s1"].message
    for seed in (1, 2):
        teacher, student = state[f"FetchReach-v4/td3/s{seed}"], state[f"FetchReach-v4/td3-demos/s{seed}"]
        assert teacher.state == student.state == "done"
        assert student.started >= teacher.ended  # dependency respected
        assert (teacher.out / "demos").exists()
        converged = state[f"FetchReach-v4/td3-converged/s{seed}"]
        assert converged.state == "done" and converged.started >= teacher.ended
        recorded = demos.load(str(teacher.out / "demos-latest-2"))  # 2 successes of the final policy
        assert recorded.n_episodes == 2 and recorded.success.all()
        assert json.loads((converged.out / "config.json").read_text())["config"]["demos"]["dataset"].endswith(
            "demos-latest-2"
        )
    spans = [(r.started, r.ended) for r in s.runs]
    for t0, _ in spans:  # at most --jobs runs at any start time
        assert sum(a <= t0 < b for a, b in spans) <= 2
    assert any(line.startswith("sweep: ") and "running" in line for line in lines)
    report = results.report(results.find_runs([tmp_path / "out"]))
    assert {r.variant for r in report} >= {"td3", "td3-demos"}
    # run again: finished runs are skipped; with more epochs they resume from their checkpoints
    again = sweep.load(spec, tmp_path / "out", jobs=2, log=lines.append)
    for r in again.runs:
        if r.variant == "broken":
            r.state = "skipped"
    sweep.run(again, poll_s=0.2)
    assert all(r.message == "finished earlier" for r in again.runs if r.variant != "broken")
    spec.write_text(body.replace("epochs = 1\n", "epochs = 2\n", 1))
    longer = sweep.load(spec, tmp_path / "out", jobs=2, log=lines.append)
    longer.runs = [r for r in longer.runs if r.variant == "td3"]
    assert sweep.run(longer, poll_s=0.2) == 0
    assert all(r.resumed and r.epochs_done() == 2 for r in longer.runs)


@pytest.mark.integration
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_sweep_interrupt_checkpoints_its_runs_and_resumes(tmp_path, sig):
    body = (
        '[sweep]\nenvs = ["FetchReach-v4"]\nseeds = [1]\njobs = 1\n'
        + QUICK_DEFAULTS.replace("epochs = 1", "epochs = 30")
        + '[variants.td3]\nalgo = "td3"\n'
    )
    spec = spec_file(tmp_path, body)
    out = tmp_path / "out"
    proc = subprocess.Popen(
        herkit_cmd("sweep", str(spec), "--out", str(out)),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    run = out / "FetchReach-v4" / "td3" / "s1"
    deadline = time.monotonic() + 120
    while not (run / "checkpoints" / "latest.pt").exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert (run / "checkpoints" / "latest.pt").exists(), "no checkpoint within 120 s"
    trainers = children_of(proc.pid)
    assert len(trainers) == 1
    proc.send_signal(sig)
    assert proc.wait(timeout=120) == 130
    assert "run `herkit sweep" in proc.stderr.read()
    summary = json.loads((out / "sweep.json").read_text())["runs"]["FetchReach-v4/td3/s1"]
    assert summary["state"] == "interrupted"
    assert "stopped by SIGINT; checkpoint written" in (run / "sweep.log").read_text()
    assert not any(alive(pid) for pid in trainers)  # no orphaned training left behind
    epochs = len((run / "progress.csv").read_text().splitlines()) - 1
    assert 1 <= epochs < 30
    again = sweep.load(spec, out, jobs=1, log=lambda line: None)
    assert again.runs[0].epochs_done() == epochs and "--resume" in sweep._command(again.runs[0])


def alive(pid):
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def children_of(pid):
    """Processes whose parent was ``pid`` and that still run (from /proc, no psutil needed)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            found.append(int(stat.parent.name))
    return found


def test_sweep_run_finished_by_epochs_or_by_reaching_its_success_target(tmp_path):
    from herkit.runtime.logger import write_progress

    run = sweep.SweepRun("FetchReach-v4", "v", 1, tmp_path, {}, target=5, stop_at_success=0.9)
    assert not run.finished()  # no progress yet
    write_progress(tmp_path / "progress.csv", [{"epoch": 1, "test/success_rate": 0.5}])
    assert not run.finished()
    write_progress(
        tmp_path / "progress.csv", [{"epoch": 1, "test/success_rate": 0.5}, {"epoch": 2, "test/success_rate": 0.9}]
    )
    assert run.finished()
    run.stop_at_success = None
    assert not run.finished()  # 2 of 5 epochs
    run.target = 2
    assert run.finished()


def test_sweep_runs_get_a_core_share_not_a_thread_count(tmp_path, monkeypatch):
    from herkit.core.machine import CORES_VARIABLE, available_cores

    run = sweep.SweepRun("FetchReach-v4", "v", 1, tmp_path / "r", {"env_id": "FetchReach-v4", "overlap_rollouts": True})
    run.out.mkdir()
    cmd = sweep._command(run)
    # No --threads: the run picks its threads within its cores (with overlap, one fewer for the rollouts).
    assert "--threads" not in cmd and cmd[cmd.index("--out") + 1] == str(run.out)
    assert "overlap_rollouts = true" in (run.out / "sweep_config.toml").read_text()
    machine = available_cores()
    monkeypatch.setenv(CORES_VARIABLE, "1")
    assert available_cores() == 1
    monkeypatch.setenv(CORES_VARIABLE, str(machine + 5))
    assert available_cores() == machine  # never more than the affinity mask


def test_a_variants_preset_sits_between_the_specs_defaults_and_the_variant(tmp_path):
    spec = spec_file(
        tmp_path,
        '[sweep]\nenvs = ["FetchPush-v4"]\n[defaults]\nalgo = "td3"\nprecision = "fp32"\n'
        '[variants.plain]\n[variants.fast]\npreset = "fast"\n[variants.fast-td3]\npreset = "fast"\nalgo = "td3"\n',
    )
    s = sweep.load(spec, tmp_path / "out", log=lambda line: None)
    got = {r.variant: sweep.make_config(r.settings) for r in s.runs}
    assert (got["plain"].agent.algo, got["plain"].agent.precision, got["plain"].train.batches_per_cycle) == (
        "td3",
        "fp32",
        40,
    )
    assert (got["fast"].agent.algo, got["fast"].agent.precision, got["fast"].train.batches_per_cycle) == (
        "tqc",
        AUTO,
        20,
    )  # the preset beats [defaults], as on the command line it beats the defaults
    assert (got["fast-td3"].agent.algo, got["fast-td3"].train.batches_per_cycle) == ("td3", 20)
    # A preset in [defaults] is the whole spec's, under [defaults]' own keys (as in a config file).
    whole = spec_file(
        tmp_path, '[sweep]\nenvs = ["FetchPush-v4"]\n[defaults]\npreset = "fast"\nalgo = "sac"\n[variants.a]\n'
    )
    (run,) = sweep.load(whole, tmp_path / "out2", log=lambda line: None).runs
    config = sweep.make_config(run.settings)
    assert (config.agent.algo, config.agent.precision, config.train.preset) == ("sac", AUTO, "fast")


@pytest.mark.parametrize(
    ("code", "epochs_done", "state"),
    [
        (143, 0, "interrupted"),
        (130, 0, "interrupted"),
        (-15, 0, "interrupted"),
        (-2, 0, "interrupted"),
        (143, 2, "done"),  # stopped just after its last epoch: finished
        (1, 0, "failed"),
    ],
)
def test_a_training_stopped_by_a_signal_is_interrupted_not_failed_and_its_student_is_skipped(
    tmp_path, monkeypatch, code, epochs_done, state
):
    from herkit.runtime.logger import write_progress

    body = '[sweep]\nenvs = ["FetchReach-v4"]\n[defaults]\nepochs = 2\n[variants.a]\n[variants.b]\ndemos_from = "a"\n'
    s = sweep.load(spec_file(tmp_path, body), tmp_path / "out", jobs=1, log=lambda line: None)
    started = []

    class Exited:  # a training process that has already ended with ``code``
        returncode = code

        def poll(self):
            return code

    def start(run, cores):
        started.append(run.name)
        run.out.mkdir(parents=True, exist_ok=True)
        (run.out / "sweep.log").write_text("herkit: error: the learner's loss is not finite\n")
        if epochs_done:
            write_progress(
                run.out / "progress.csv", [{"epoch": e + 1, "test/success_rate": 0.1} for e in range(epochs_done)]
            )
        run.process, run.state, run.started = Exited(), "running", time.time()
        run.process.log = open(run.out / "sweep.log")  # noqa: SIM115 (closed by _finish)

    polls = []

    def sleep(seconds):  # a student left waiting forever would hang the sweep: fail instead
        polls.append(seconds)
        assert len(polls) < 100, "the sweep kept waiting"

    monkeypatch.setattr(sweep, "_start", start)
    monkeypatch.setattr(sweep.time, "sleep", sleep)
    assert sweep.run(s, poll_s=0.01) == (1 if state == "done" else 2)  # runs not done
    teacher, student = s.runs
    assert started == [teacher.name] and (teacher.state, student.state) == (state, "skipped")
    if state == "done":  # it recorded no demos (none in its run directory): skipped for that
        assert "recorded no successful test episodes" in student.message
    else:
        assert f"its demonstrator {teacher.name} {state}" == student.message
    if state == "interrupted":
        assert "run the sweep again to resume" in teacher.message and "interrupted" in sweep.status_line(s)
    elif state == "failed":
        assert "not finite" in teacher.message
    summary = json.loads((tmp_path / "out" / "sweep.json").read_text())["runs"]
    assert summary[teacher.name]["state"] == state


def test_the_summary_of_a_sweep_of_one_seed_keeps_the_other_seeds_entries(tmp_path):
    body = '[sweep]\nenvs = ["FetchReach-v4"]\nseeds = [1, 2]\n' + QUICK_DEFAULTS + '[variants.td3]\nalgo = "td3"\n'
    spec, out = spec_file(tmp_path, body), tmp_path / "out"
    out.mkdir()
    earlier = {"FetchReach-v4/td3/s1": {"state": "done"}, "FetchReach-v4/td3/s2": {"state": "interrupted"}}
    (out / "sweep.json").write_text(json.dumps({"spec": "spec.toml", "runs": earlier}))
    s = sweep.load(spec, out, jobs=1, log=lambda line: None, seeds=[2])
    s.runs[0].state, s.runs[0].message = "done", ""
    sweep._write_summary(s)
    runs = json.loads((out / "sweep.json").read_text())["runs"]
    assert runs["FetchReach-v4/td3/s1"] == {"state": "done"}  # not this invocation's: kept as it was
    assert runs["FetchReach-v4/td3/s2"]["state"] == "done" and runs["FetchReach-v4/td3/s2"]["seed"] == 2
    assert runs["FetchReach-v4/td3/s2"]["spec"] == str(spec)
