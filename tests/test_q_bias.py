"""scripts/q_bias.py (issue 31): returns continued past the time limit, the bias of Q1 and of the twin
minimum per group of steps, and a run's checkpoint measured end to end."""

import json

import numpy as np
import pytest
import torch

from herkit.lab.q_bias import actor_gap, discounted_returns, main, roll, summarise
from tests.conftest import QUICK, run_herkit


def test_returns_continue_past_the_time_limit_with_the_last_reward():
    # gamma 0.5: a goal reached at the last step is worth 0 from then on; -1 kept forever is -2
    assert discounted_returns(np.array([-1.0, -1.0, 0.0]), 0.5).tolist() == [-1.5, -1.0, 0.0]
    assert discounted_returns(np.array([-1.0, -1.0, -1.0]), 0.5).tolist() == [-2.0, -2.0, -2.0]
    # left at the goal and lost again: the last reward decides the tail, not the best one
    assert discounted_returns(np.array([0.0, 0.0, -1.0]), 0.5).tolist() == [-0.5, -1.0, -2.0]
    # an episode the env ended is worth nothing after it (PointMaze's single reward of 1 on success)
    assert discounted_returns(np.array([0.0, 0.0, 1.0]), 0.5, terminated=True).tolist() == [0.25, 0.5, 1.0]


class Rising:
    """A stub goal env: the observation is the step count, the object rises 1 cm a step from step 1,
    the reward is -1 until step ``reach`` (0 from then on), and it ends there if ``ends``; success is
    reported under maze envs' "success" key."""

    def __init__(self, reach: int, ends: bool) -> None:
        self.reach, self.ends, self.t = reach, ends, 0

    def obs(self) -> dict:
        z = 0.4 + 0.01 * max(self.t - 1, 0)
        return {"observation": np.array([self.t, 0.0]), "achieved_goal": np.array([0.0, 0.0, z]),
                "desired_goal": np.array([1.0, 1.0, 1.0])}  # fmt: skip

    def reset(self, seed: int) -> tuple:
        self.t = 0
        return self.obs(), {}

    def step(self, action: np.ndarray) -> tuple:
        self.t += 1
        reached = self.t >= self.reach
        return self.obs(), 0.0 if reached else -1.0, self.ends and reached, False, {"success": float(reached)}


class Doubling:
    """A stub policy: its normaliser doubles the observation, its action is the step count."""

    def normalizer(self, obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        return np.concatenate([2 * obs, goal], axis=1)

    def __call__(self, observation: dict) -> np.ndarray:
        return np.array([observation["observation"][0], 0.0], np.float32)


def test_each_step_pairs_the_critic_s_input_before_the_step_with_the_return_from_it():
    steps = roll(Rising(reach=4, ends=False), Doubling(), horizon=5, gamma=0.5, episodes=2, seed=0)
    assert steps.inputs[:5, 0].tolist() == [0, 2, 4, 6, 8]  # s_t normalised, not s_{t+1}
    assert steps.actions[:5, 0].tolist() == [0, 1, 2, 3, 4]
    # rewards -1 -1 -1 0 0 for steps 0-4 (reached on the 4th step), then 0 kept after the time limit
    assert steps.returns[:5].tolist() == discounted_returns(np.array([-1, -1, -1, 0, 0.0]), 0.5).tolist()
    assert steps.returns[:5].tolist() == [-1.75, -1.5, -1.0, 0.0, 0.0]
    # the object at s_t: 0.40 0.40 0.41 0.42 0.43, so lifted 2 cm from step 3 on
    assert steps.lifted[:5].tolist() == [False, False, False, True, True]
    assert steps.success.tolist() == [True] * 10 and steps.outcomes.tolist() == [True, True]
    ended = roll(Rising(reach=3, ends=True), Doubling(), horizon=5, gamma=0.5, episodes=1, seed=0)
    assert ended.returns.tolist() == [-1.5, -1.0, 0.0]  # three steps, nothing after the terminal one
    never = roll(Rising(reach=9, ends=False), Doubling(), horizon=3, gamma=0.5, episodes=1, seed=0)
    assert never.returns.tolist() == [-2.0, -2.0, -2.0] and never.outcomes.tolist() == [False]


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


class Bowl:
    """A toy critic: Q1(s, a) = -sum((a - c)^2), its best action c = (0.5, -2) (outside the bounds in
    the second dimension: the best action in them is -1 there)."""

    def q1(self, inputs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return -(action - torch.tensor([0.5, -2.0])).square().sum(dim=-1)


def test_the_actor_gap_is_the_objective_at_the_best_action_in_bounds_less_the_actor_s():
    inputs = np.zeros((3, 1), np.float32)
    actions = np.array([[0.5, -1.0], [0.0, 0.0], [-1.0, 1.0]], np.float32)
    # J(a) = Q1 - l2 * mean(a^2); with l2 = 0 the best in bounds is (0.5, -1): J = -1
    gap = actor_gap(Bowl(), inputs, actions, max_action=1.0, action_l2=0.0)
    assert gap.tolist() == pytest.approx([0.0, -1.0 - (-0.25 - 4.0), -1.0 - (-2.25 - 9.0)], abs=1e-3)
    # with l2 = 1: J = -(a1 - .5)^2 - (a2 + 2)^2 - (a1^2 + a2^2) / 2, maximised at a1 = 1/3, a2 = -1 (bound)
    best = -((1 / 3 - 0.5) ** 2) - 1.0 - ((1 / 3) ** 2 + 1.0) / 2
    at_zero = -(0.25 + 4.0)
    assert actor_gap(Bowl(), inputs[1:2], actions[1:2], 1.0, 1.0)[0] == pytest.approx(best - at_zero, abs=1e-3)
    summary = summarise(np.zeros((2, 3)), np.zeros(3), {"all": np.ones(3, bool)}, gap)
    assert summary["all"]["actor_gap"] == pytest.approx(gap.mean())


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
    assert every["actor_gap"] >= 0.0
    assert "| all | 100 |" in capsys.readouterr().out


def test_a_run_without_a_checkpoint_is_one_line_and_status_1(tmp_path, capsys):
    assert main([str(tmp_path / "no-run")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("q_bias: error: no usable checkpoint at") and "\n" not in err
