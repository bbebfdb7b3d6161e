"""scripts/q_bias.py (issue 31): returns continued past the time limit, the bias of Q1 and of the twin
minimum per group of steps, and a run's checkpoint measured end to end."""

import json

import numpy as np
import pytest

from herkit.lab.q_bias import discounted_returns, main, summarise
from tests.conftest import QUICK, run_herkit


def test_returns_continue_past_the_time_limit_with_the_last_reward():
    # gamma 0.5: a goal reached at the last step is worth 0 from then on; -1 kept forever is -2
    assert discounted_returns(np.array([-1.0, -1.0, 0.0]), 0.5).tolist() == [-1.5, -1.0, 0.0]
    assert discounted_returns(np.array([-1.0, -1.0, -1.0]), 0.5).tolist() == [-2.0, -2.0, -2.0]
    # left at the goal and lost again: the last reward decides the tail, not the best one
    assert discounted_returns(np.array([0.0, 0.0, -1.0]), 0.5).tolist() == [-0.5, -1.0, -2.0]


def test_the_bias_is_each_critic_s_q_less_the_return_over_each_group_s_steps():
    q = np.array([[-1.0, -2.0, -4.0], [-3.0, -1.0, -4.0]])  # two critics, three steps
    returns = np.array([-2.0, -2.0, -3.0])
    groups = {"all": np.ones(3, bool), "first two": np.array([True, True, False]), "none": np.zeros(3, bool)}
    out = summarise(q, returns, groups)
    assert out["all"]["steps"] == 3 and out["all"]["return"] == pytest.approx(-7 / 3)
    assert out["all"]["q"] == pytest.approx([-7 / 3, -8 / 3])
    assert out["all"]["q_min"] == pytest.approx(-3.0)  # min per step (-3, -2, -4), not the min of the means
    assert out["all"]["bias_q1"] == pytest.approx(0.0) and out["all"]["bias_min"] == pytest.approx(-2 / 3)
    assert out["first two"]["bias_q1"] == pytest.approx(0.5) and out["first two"]["bias_min"] == pytest.approx(-0.5)
    assert out["none"] == {"steps": 0}


@pytest.mark.integration
def test_a_run_s_critic_is_measured_against_its_policy_s_returns(tmp_path, capsys):
    run = tmp_path / "run"
    assert run_herkit("train", *QUICK, "--epochs", "1", "--out", str(run)).returncode == 0
    out = tmp_path / "q.json"
    assert main([str(run), "--episodes", "2", "--json", str(out)]) == 0
    result = json.loads(out.read_text())[str(run)]
    every = result["groups"]["all"]
    assert result["algo"] == "td3" and result["epoch"] == 1 and every["steps"] == 2 * 50
    assert -50.0 <= every["return"] <= 0.0 and len(every["q"]) == 2
    assert every["q_min"] <= min(every["q"]) and every["bias_min"] <= every["bias_q1"]
    assert "| all | 100 |" in capsys.readouterr().out
