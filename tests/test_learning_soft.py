"""Learning tier: SAC+HER and TQC+HER on FetchReach-v4 through the CLI (see tests/test_learning.py)."""

import pytest

from tests.test_learning import reach_learns

pytestmark = pytest.mark.learning


@pytest.mark.parametrize("algo", ["sac", "tqc"])
def test_soft_learners_learn_fetch_reach_within_ten_epochs(tmp_path, algo):
    reach_learns(tmp_path, algo)
