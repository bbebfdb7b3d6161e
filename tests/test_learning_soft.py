"""Learning tier: SAC+HER and TQC+HER through the CLI on FetchReach-v4, and SAC on an env that ends
its episodes on success (see tests/test_learning.py)."""

import pytest

from tests.conftest import column, run_herkit
from tests.test_learning import reach_learns

pytestmark = pytest.mark.learning


@pytest.mark.parametrize("algo", ["sac", "tqc"])
def test_soft_learners_learn_fetch_reach_within_ten_epochs(tmp_path, algo):
    reach_learns(tmp_path, algo)


def test_sac_learns_an_env_that_pays_once_on_success_at_its_defaults(tmp_path):
    """PointMaze's rewards on the point env: 1 for reaching the goal, which ends the episode, else 0.
    SAC's default there keeps the entropy bonus out of the critic's target. With the bonus in it
    (``--entropy-in-target``) a reached goal ends the bonus stream, so the policy is paid to avoid
    goals: measured with seed 0, 0.00 at all 8 tests and Q up to 16 where the returns lie in [0, 1];
    without it 0.95 at epoch 6 and Q within [0.38, 0.76] (docs/semantics.md, "SAC and TQC")."""
    run = tmp_path / "sac"
    r = run_herkit(
        "train", "--env", "tests.goal_envs:PointGoalPaysOnSuccess-v0", "--algo", "sac", "--epochs", "8",
        "--cycles", "10", "--hidden-size", "64", "--test-rollouts", "20", "--seed", "0", "--threads", "1",
        "--out", str(run),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "(no entropy in the target)" in r.stdout.splitlines()[0]
    success, q = column(run, "test/success_rate"), column(run, "q/mean")
    assert max(success) >= 0.9, success
    assert max(q) <= 1.5, q  # the returns lie in [0, 1]
