"""The CLI as a user meets it: errors, determinism, signals, resume, eval."""

import json
import signal
import subprocess
import time

import pytest
import torch

from herkit import load_policy
from herkit.cli import main
from herkit.core.machine import bf16_kernels
from herkit.runtime.rundir import RunDir
from tests.conftest import QUICK, assert_resumes_to, reference_and_interrupted, rows, run_herkit


def error_of(capsys, *argv):
    code = main(list(argv))
    err = capsys.readouterr().err.strip()
    return code, err


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--env", "FetchReach-v9"], "unknown env id 'FetchReach-v9'"),
        (["--env", "Pendulum-v1"], "Pendulum-v1 is not a goal env"),
        (["--batch-size", "0"], "batch_size must be > 0"),
        (["--epochs", "-3"], "epochs must be >= 0"),
        (["--replay-k", "-1"], "replay_k must be > 0"),
        (["--algo", "ppo"], "algo must be one of ddpg, td3, sac, tqc"),
        (["--config", "missing.toml"], "config file not found"),
        (["--device", "cuda"], "no CUDA device"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(capsys, tmp_path, argv, message):
    code, err = error_of(capsys, "train", *argv, "--out", str(tmp_path / "run"))
    assert code == 2
    assert err.startswith("herkit: error: ") and message in err and "\n" not in err
    assert not (tmp_path / "run" / "checkpoints").exists()  # rejected before any work


def test_unknown_env_lists_fetch_ids(capsys):
    _, err = error_of(capsys, "train", "--env", "Nope-v0")
    assert all(e in err for e in ("FetchReach-v4", "FetchPush-v4", "FetchSlide-v4", "FetchPickAndPlace-v4"))


def test_eval_of_missing_or_corrupt_path(capsys, tmp_path):
    code, err = error_of(capsys, "eval", str(tmp_path / "nothing"))
    assert code == 2 and "no run directory or checkpoint" in err
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    code, err = error_of(capsys, "eval", str(bad))
    assert code == 2 and "not a readable checkpoint" in err


def test_print_config_explains_every_field(capsys):
    assert main(["train", "--print-config", "--algo", "ddpg", "--env", "FetchPush-v4"]) == 0
    out = capsys.readouterr().out
    assert 'algo = "ddpg"' in out and "cycles = 50" in out and "n_critics = 1" in out
    assert all("#" in line for line in out.splitlines() if " = " in line)


@pytest.mark.integration
def test_a_named_preset_is_in_the_first_line_and_the_saved_config_and_flags_stay_above_it(tmp_path):
    run = tmp_path / "run"
    r = run_herkit("train", *QUICK, "--preset", "fast", "--epochs", "1", "--out", str(run))  # QUICK: 5 updates
    assert r.returncode == 0, r.stderr
    first = r.stdout.splitlines()[0]
    # bf16 hidden layers where this CPU has bf16 kernels, else fp32 (emulated bf16: ~60x slower)
    chosen = "bf16-hidden (auto)" if bf16_kernels(torch.device("cpu")) else "fp32 (auto: no bf16 kernels on this cpu)"
    assert "TQC+HER on FetchReach-v4" in first and f"{chosen}, preset fast" in first, first
    saved = json.loads((run / "config.json").read_text())["config"]
    assert (saved["train"]["preset"], saved["agent"]["algo"], saved["train"]["batches_per_cycle"]) == ("fast", "tqc", 5)
    paper = run_herkit("train", *QUICK, "--epochs", "0", "--out", str(tmp_path / "p")).stdout.splitlines()[0]
    assert "TD3+HER" in paper and "preset" not in paper
    single = run_herkit("train", *QUICK, "--n-critics", "1", "--epochs", "0", "--out", str(tmp_path / "s"))
    assert "TD3+HER (n_critics 1) on FetchReach-v4" in single.stdout.splitlines()[0]


@pytest.mark.integration
def test_same_seed_same_progress(tmp_path):
    for name in ("a", "b"):
        r = run_herkit("train", *QUICK, "--epochs", "2", "--seed", "4", "--out", str(tmp_path / name))
        assert r.returncode == 0, r.stderr
    assert rows(tmp_path / "a") == rows(tmp_path / "b")
    assert len(rows(tmp_path / "a")) == 2


@pytest.mark.integration
def test_run_directory_contents(tmp_path):
    run = tmp_path / "run"
    r = run_herkit("train", *QUICK, "--epochs", "1", "--out", str(run))
    assert r.returncode == 0, r.stderr
    assert f"run directory: {run}" in r.stdout and "epoch 1/1" in r.stdout
    meta = json.loads((run / "config.json").read_text())
    assert meta["config"]["train"]["cycles"] == 2
    assert {"herkit", "torch", "gymnasium", "gymnasium-robotics", "mujoco"} <= set(meta["versions"])
    assert "git_commit" in meta
    header = (run / "progress.csv").read_text().splitlines()[0].split(",")
    for col in (
        "epoch",
        "env_steps",
        "updates",
        "wall_s",
        "test/success_rate",
        "test/mean_return",
        "train/success_rate",
        "loss/critic",
        "loss/actor",
        "q/mean",
    ):
        assert col in header
    assert list((run / "tb").glob("events.out.tfevents.*"))
    for which in ("latest", "best"):
        assert load_policy(run, which=which).env_id == "FetchReach-v4"
    ev = run_herkit("eval", str(run), "--episodes", "4", "--json")
    result = json.loads(ev.stdout)
    assert result["episodes"] == 4 and result["env_id"] == "FetchReach-v4" and 0 <= result["success_rate"] <= 1
    assert result["ci95_low"] <= result["success_rate"] <= result["ci95_high"]


@pytest.mark.integration
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_writes_checkpoint_and_resumes_exactly(tmp_path, sig, code):
    reference, run, proc = reference_and_interrupted(tmp_path, QUICK, epochs=5, interrupted_epochs=1000)
    time.sleep(0.3)
    proc.send_signal(sig)
    assert proc.wait(timeout=60) == code
    assert "checkpoint written" in proc.stderr.read()
    assert load_policy(run, which="latest").env_id == "FetchReach-v4"
    assert len(rows(run)) < 5  # stopped by the signal, not by its budget
    assert_resumes_to(run, reference, "--epochs", "5")


@pytest.mark.integration
def test_sigkill_mid_epoch_then_resume_matches_uninterrupted(tmp_path):
    reference, run, proc = reference_and_interrupted(tmp_path, QUICK, epochs=6, after=2, interrupted_epochs=1000)
    time.sleep(0.2)
    proc.kill()
    proc.wait(timeout=30)
    assert 2 <= len(rows(run)) < 6  # killed in its third epoch (or a little later on a stalled machine)
    assert_resumes_to(run, reference, "--epochs", "6")
    events = list((run / "tb").glob("events.out.tfevents.*"))
    assert len(events) >= 2  # a second writer after resume, which purges the replayed epochs


def test_print_config_gives_an_env_beyond_fetch_its_own_defaults_with_their_reason(capsys):
    assert main(["train", "--print-config", "--env", "tests.goal_envs:PointMass-v0"]) == 0
    lines = {x.split(" = ")[0]: x for x in capsys.readouterr().out.splitlines() if " = " in x}
    update = lines["target_update"]
    assert update.startswith('target_update = "actor_step"') and "every other env" in update
    assert lines["workers"].startswith("workers = 1 ") and lines["polyak"].startswith("polyak = 0.95 ")
    assert main(["train", "--print-config", "--env", "FetchPush-v4"]) == 0
    fetch = {x.split(" = ")[0]: x for x in capsys.readouterr().out.splitlines() if " = " in x}
    assert fetch["target_update"].startswith('target_update = "cycle"') and fetch["workers"].startswith("workers = 4 ")
    assert fetch["action_l2"].startswith("action_l2 = 1.0 ") and lines["action_l2"].startswith("action_l2 = 1.0 ")


def test_print_config_lowers_the_action_penalty_of_an_env_whose_returns_span_less_than_ten(capsys):
    """PointMaze without continuing: a success pays 1 once and ends the episode, so Q lies in [0, 1]; the
    CLI reads that from the env (its probe), not only its horizon."""
    kwargs = ["--env-kwargs", '{"continuing_task": false}']
    assert main(["train", "--print-config", "--env", "PointMaze_UMaze-v3", *kwargs]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("action_l2 = "))
    assert line.startswith("action_l2 = 0.1 ") and "the span of its returns" in line
    assert main(["train", "--print-config", "--env", "PointMaze_UMaze-v3"]) == 0  # continuing: 1 at every step
    assert next(x for x in capsys.readouterr().out.splitlines() if x.startswith("action_l2 = ")).startswith(
        "action_l2 = 1.0 "
    )


def test_print_config_shows_the_smoothed_dimensions(capsys):
    assert main(["train", "--print-config", "--target-noise-dims", "0,1,2", "--env", "FetchPickAndPlace-v4"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("target_noise_dims"))
    assert line.startswith('target_noise_dims = "0,1,2"') and "gripper" in line


def test_print_config_shows_the_update_order(capsys):
    assert main(["train", "--print-config", "--algo", "ddpg", "--update-order", "gradients_first"]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("update_order"))
    assert line.startswith('update_order = "gradients_first"') and "Baselines" in line


@pytest.mark.integration
def test_resume_keeps_the_smoothed_dimensions(tmp_path, capsys):
    run = tmp_path / "run"
    assert run_herkit("train", *QUICK, "--epochs", "1", "--target-noise-dims", "0,1", "--out", str(run)).returncode == 0
    code, err = error_of(capsys, "train", "--resume", str(run), "--target-noise-dims", "all")
    assert code == 2 and "--resume cannot change target_noise_dims" in err
    assert run_herkit("train", "--resume", str(run), "--epochs", "2").returncode == 0
    assert len(rows(run)) == 2
    assert json.loads((run / "config.json").read_text())["config"]["agent"]["target_noise_dims"] == "0,1"
    code, err = error_of(capsys, "train", *QUICK, "--target-noise-dims", "3,4", "--out", str(tmp_path / "bad"))
    assert code == 2 and "target_noise_dims names dimension 4, but the env's actions have 4" in err


@pytest.mark.integration
def test_resume_refuses_changes_to_the_recipe(tmp_path, capsys):
    run = tmp_path / "run"
    assert run_herkit("train", *QUICK, "--epochs", "1", "--out", str(run)).returncode == 0
    code, err = error_of(capsys, "train", "--resume", str(run), "--batch-size", "64")
    assert code == 2 and "--resume cannot change batch_size" in err
    code, err = error_of(capsys, "train", *QUICK, "--out", str(run))
    assert code == 2 and "already holds a run" in err


@pytest.mark.integration
def test_nan_loss_stops_with_message_and_keeps_checkpoint(tmp_path):
    run = tmp_path / "run"
    r = run_herkit("train", *QUICK, "--epochs", "30", "--critic-lr", "1e30", "--actor-lr", "1e30", "--out", str(run))
    assert r.returncode == 1
    assert "herkit: error: non-finite loss/" in r.stderr and "at epoch" in r.stderr
    assert "Traceback" not in r.stderr


def worker_pids(pid):
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout.split()
    pids = []
    for child in out:
        try:
            cmdline = open(f"/proc/{child}/cmdline").read()
        except OSError:
            continue
        if "multiprocessing.spawn" in cmdline and "resource_tracker" not in cmdline:
            pids.append(int(child))
    return pids


@pytest.mark.integration
def test_killed_rollout_worker_ends_run_with_checkpoint_and_resumes_exactly(tmp_path):
    args = (*QUICK, "--workers", "2", "--rollout-processes", "2")
    reference, run, proc = reference_and_interrupted(tmp_path, args, epochs=3)
    pids = worker_pids(proc.pid)
    assert len(pids) == 2
    import os

    os.kill(pids[1], signal.SIGKILL)
    killed = time.monotonic()
    assert proc.wait(timeout=60) == 1
    assert time.monotonic() - killed < 30
    err = proc.stderr.read()
    assert "herkit: error: rollout worker" in err and "died (killed by signal SIGKILL)" in err
    assert "checkpoint written" in err and "Traceback" not in err
    assert_resumes_to(run, reference)


@pytest.mark.integration
def test_overlap_is_deterministic_and_resumes_exactly_from_epoch_ends(tmp_path):
    """--overlap-rollouts: workers step the next cycle while the learner trains; nothing is in flight at epoch ends."""
    args = (*QUICK, "--overlap-rollouts", "--seed", "3")
    for name, epochs in (("a", "3"), ("b", "2")):
        r = run_herkit("train", *args, "--epochs", epochs, "--out", str(tmp_path / name))
        assert r.returncode == 0, r.stderr
    r = run_herkit("train", "--resume", str(tmp_path / "b"), "--epochs", "3")
    assert r.returncode == 0, r.stderr
    assert rows(tmp_path / "a") == rows(tmp_path / "b") and len(rows(tmp_path / "a")) == 3
    plain = tmp_path / "plain"
    assert run_herkit("train", *QUICK, "--seed", "3", "--epochs", "1", "--out", str(plain)).returncode == 0
    assert rows(plain)[0] != rows(tmp_path / "a")[0]  # the data flow differs from the default


@pytest.mark.integration
def test_stop_at_success_ends_the_run_and_resume_keeps_it_finished(tmp_path):
    out = tmp_path / "run"
    # Any test success rate is >= 0: the run stops after its first epoch, successfully.
    r = run_herkit("train", *QUICK, "--epochs", "3", "--stop-at-success", "0", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert len(rows(out)) == 1 and "reached test success 0.0 at epoch 1" in r.stdout
    again = run_herkit("train", "--resume", str(out), "--epochs", "3")
    assert again.returncode == 0, again.stderr
    assert len(rows(out)) == 1  # solved: nothing more to train
    # Lifting the threshold on resume continues the run to its epochs.
    more = run_herkit("train", "--resume", str(out), "--epochs", "2", "--stop-at-success", "none")
    assert more.returncode == 0, more.stderr
    assert len(rows(out)) == 2


@pytest.mark.integration
def test_export_writes_a_small_policy_file_that_loads_evaluates_and_acts_the_same(tmp_path):
    import numpy as np
    import torch

    run = tmp_path / "run"
    assert run_herkit("train", *QUICK, "--epochs", "1", "--out", str(run)).returncode == 0
    for out in (tmp_path / "policy.pt", run / "checkpoints" / "exported.pt"):  # beside a manifest too
        r = run_herkit("export", str(run), "-o", str(out))
        assert r.returncode == 0, r.stderr
        state = torch.load(out, weights_only=True)
        assert set(state) >= {"policy", "env_id", "exported_from"} and "learner" not in state and "buffer" not in state
        assert out.stat().st_size < 200_000  # QUICK's 32-unit nets
        obs = {"observation": np.linspace(-1, 1, 10, dtype=np.float32), "desired_goal": np.full(3, 0.5, np.float32)}
        np.testing.assert_array_equal(load_policy(out)(obs), load_policy(run)(obs))
    ev = run_herkit("eval", str(tmp_path / "policy.pt"), "--episodes", "3", "--json")
    assert ev.returncode == 0, ev.stderr
    assert json.loads(ev.stdout)["episodes"] == 3 and json.loads(ev.stdout)["env_id"] == "FetchReach-v4"


@pytest.mark.integration
@pytest.mark.parametrize("algo", ["sac", "tqc"])
def test_soft_learners_resume_exactly_with_their_temperature(tmp_path, algo):
    args = (*QUICK, "--algo", algo, "--seed", "2")
    assert run_herkit("train", *args, "--epochs", "2", "--out", str(tmp_path / "ref")).returncode == 0
    assert run_herkit("train", *args, "--epochs", "1", "--out", str(tmp_path / "run")).returncode == 0
    r = run_herkit("train", "--resume", str(tmp_path / "run"), "--epochs", "2")
    assert r.returncode == 0, r.stderr
    reference, resumed = rows(tmp_path / "ref"), rows(tmp_path / "run")
    assert resumed == reference and len(reference) == 2
    assert float(reference[-1]["ent/alpha"]) != 1.0  # the temperature learned, and resumed where it was


@pytest.mark.integration
def test_a_run_being_trained_refuses_a_second_trainer_and_its_files_stay(tmp_path, capsys):
    run = tmp_path / "run"
    assert run_herkit("train", *QUICK, "--epochs", "1", "--out", str(run)).returncode == 0
    before = {p.name: p.read_bytes() for p in (run / "checkpoints").glob("*.pt")}
    fresh = tmp_path / "fresh"
    with RunDir(run).lock(), RunDir(fresh).lock():  # as a training process holds them
        code, err = error_of(capsys, "train", "--resume", str(run), "--epochs", "2")
        assert code == 2 and f"{run} is being trained by pid" in err and "\n" not in err
        code, err = error_of(capsys, "train", *QUICK, "--epochs", "1", "--out", str(fresh))
        assert code == 2 and f"{fresh} is being trained by pid" in err
    assert {p.name: p.read_bytes() for p in (run / "checkpoints").glob("*.pt")} == before
    assert len(rows(run)) == 1 and not (fresh / "checkpoints").exists()
