from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from herkit.envs import EnvSpec

ROOT = Path(__file__).resolve().parents[1]


def herkit_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "herkit", *args]


def run_herkit(*args: str, timeout: float = 600, **kwargs) -> subprocess.CompletedProcess[str]:
    """Run the real CLI in a subprocess (exit codes, signals, output as a user sees them)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.run(herkit_cmd(*args), capture_output=True, text=True, timeout=timeout, env=env, **kwargs)


# A tiny FetchReach config for fast CLI tests: a few cycles, small nets, small buffer.
QUICK = (
    "--env",
    "FetchReach-v4",
    "--cycles",
    "2",
    "--batches-per-cycle",
    "5",
    "--test-rollouts",
    "2",
    "--hidden-size",
    "32",
    "--buffer-size",
    "5000",
    "--device",
    "cpu",
    "--threads",
    "1",
)


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Every test not marked integration or learning is in the fast unit tier (``-m unit``)."""
    for item in items:
        if not any(item.get_closest_marker(name) for name in ("integration", "learning")):
            item.add_marker(pytest.mark.unit)


@pytest.fixture
def spec() -> EnvSpec:
    return EnvSpec(env_id="Toy-v0", obs_dim=2, goal_dim=3, action_dim=2, max_action=1.0, horizon=5)


def toy_reward(achieved_goal: np.ndarray, desired_goal: np.ndarray, info=None) -> np.ndarray:
    """Fetch's reward: 0 if within 0.05, else -1."""
    d = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
    return -(d > 0.05).astype(np.float32)


def tagged_episodes(n: int, horizon: int, goal_dim: int = 3, obs_dim: int = 2, action_dim: int = 2):
    """Episodes whose achieved goals encode (episode, index) so samples can be traced to their origin."""
    ag = np.zeros((n, horizon + 1, goal_dim), np.float32)
    ag[:, :, 0] = np.arange(n)[:, None]
    ag[:, :, 1] = np.arange(horizon + 1)[None, :]
    ag[:, :, 2] = 1000.0  # real desired goals (below) never coincide with achieved ones
    obs = np.zeros((n, horizon + 1, obs_dim), np.float32)
    obs[:, :, 0] = np.arange(n)[:, None]
    obs[:, :, 1] = np.arange(horizon + 1)[None, :]
    dg = np.full((n, horizon, goal_dim), -7.0, np.float32)
    action = np.zeros((n, horizon, action_dim), np.float32)
    action[:, :, 0] = np.arange(horizon)[None, :]
    return {"obs": obs, "achieved_goal": ag, "desired_goal": dg, "action": action}


@pytest.fixture(autouse=True)
def _restore_denormals():
    """Trainer turns on flush-to-zero for speed (process-wide); keep it from leaking between tests."""
    yield
    import torch

    torch.set_flush_denormal(False)
