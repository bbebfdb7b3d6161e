"""Learning tier: real FetchReach-v4 training through the CLI (the paper's recipe, 1 worker)."""

import json

import pytest

from tests.conftest import column, run_herkit

pytestmark = pytest.mark.learning


# SAC and TQC start with a temperature of 1 (as SB3), whose entropy bonus outweighs Reach's -1 per step
# rewards until it has fallen: measured with seed 0, TQC reached 0.9 at epoch 7 (0.7 in epochs 3-4).
EPOCHS = {"td3": 5, "ddpg": 5, "sac": 10, "tqc": 10}


@pytest.mark.parametrize("algo", ["td3", "ddpg"])
def test_fetch_reach_learns_within_a_few_epochs(tmp_path, algo):
    reach_learns(tmp_path, algo)


def reach_learns(tmp_path, algo):
    """FetchReach to 0.9 within EPOCHS[algo], and the final policy at 0.9 on 50 fresh episodes
    (tests/test_learning_soft.py runs it for SAC and TQC: a file of their own, so that the suite's two
    workers each take a share of this tier)."""
    run = tmp_path / algo
    r = run_herkit(
        "train",
        "--env",
        "FetchReach-v4",
        "--algo",
        algo,
        "--epochs",
        str(EPOCHS[algo]),
        "--seed",
        "0",
        "--device",
        "cpu",
        "--threads",
        "1",  # the suite runs two test files at a time, one per core
        "--out",
        str(run),
    )
    assert r.returncode == 0, r.stderr
    success = column(run, "test/success_rate")
    assert len(success) == EPOCHS[algo]
    assert max(success) >= 0.9, f"{algo} test success per epoch: {success}"
    # The trained result: the final policy (best.pt is chosen on only 10 test episodes per epoch).
    ev = run_herkit("eval", str(run), "--checkpoint", "latest", "--episodes", "50", "--seed", "123", "--json")
    assert ev.returncode == 0, ev.stderr
    result = json.loads(ev.stdout)
    assert result["episodes"] == 50 and result["success_rate"] >= 0.9, result


@pytest.mark.learning
def test_an_env_that_ends_episodes_on_success_learns_through_the_cli(tmp_path):
    """A user's own goal env (MODULE:ID) whose episodes end when the goal is reached."""
    run = tmp_path / "point"
    r = run_herkit(
        "train", "--env", "tests.goal_envs:PointGoalEndsOnSuccess-v0", "--workers", "1", "--epochs", "12",
        "--cycles", "10", "--hidden-size", "64", "--test-rollouts", "20", "--seed", "0", "--threads", "1",
        "--out", str(run),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    success = column(run, "test/success_rate")
    steps = [int(s) for s in column(run, "env_steps")]
    assert max(success) >= 0.9, success
    per_epoch = [b - a for a, b in zip([0, *steps], steps)]
    assert per_epoch[-1] < 0.5 * 10 * 2 * 20  # episodes end on success, well before the 20-step limit
    assert per_epoch[-1] < per_epoch[0]
