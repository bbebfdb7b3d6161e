"""Every run committed under docs/results still loads as a user would load it: each exported policy
through ``herkit.load_policy`` plays an episode of its env, and each run's saved config reads back
(old key names included) and names a registered learner. A refactor that moves a module, renames a
setting or changes the policy format fails here, not in a user's hands."""

import json
from pathlib import Path

import numpy as np
import pytest

from herkit.core import registry
from herkit.core.config import from_dict
from herkit.lab.evaluate import evaluate
from herkit.runtime.policies import load_policy

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"
POLICIES = sorted(RESULTS.rglob("policy.pt"))
CONFIGS = sorted(RESULTS.rglob("config.json"))


def test_there_are_committed_runs_to_check():
    assert len(POLICIES) >= 50 and len(CONFIGS) >= len(POLICIES)


@pytest.mark.integration
@pytest.mark.parametrize("path", POLICIES, ids=lambda p: str(p.parent.relative_to(RESULTS)))
def test_each_committed_policy_loads_and_plays_an_episode(path):
    policy = load_policy(path)
    result = evaluate(policy, episodes=1, seed=3, n_envs=1)
    assert result.episodes == 1 and result.success_rate in (0.0, 1.0)
    obs = {"observation": np.zeros(policy.spec.obs_dim), "desired_goal": np.zeros(policy.spec.goal_dim)}
    action = policy(obs)
    assert action.shape == (policy.spec.action_dim,) and np.all(np.abs(action) <= policy.spec.max_action)


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: str(p.parent.relative_to(RESULTS)))
def test_each_committed_config_reads_back_and_names_a_registered_learner(path):
    saved = json.loads(path.read_text())["config"]
    config = from_dict(saved)
    assert config.resolved and config.agent.algo in registry.names()
    assert config.env.env_id == saved["env"]["env_id"] and config.train.seed == saved["train"]["seed"]
