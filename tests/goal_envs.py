"""Goal envs of a 'user's own package', for the tests: ``--env tests.goal_envs:PointGoal-v0``.

Importing this module registers them, which is what Gymnasium's ``module:EnvId`` syntax relies on.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class PointGoalEnv(gym.Env):
    """A point on a plane moved by the action; the goal is another point; reward -1 until within reach."""

    def __init__(
        self,
        distance_threshold: float = 0.1,
        terminate_on_success: bool = False,
        speed: float = 0.3,
        terminate_at_step: int | None = None,
        success_key: str | None = "is_success",  # "success" as gymnasium-robotics' mazes; None: not reported
        vectorised: bool = True,
        dims: int = 2,
        pays_on_success: bool = False,  # rewards 1 / 0 (PointMaze's) instead of 0 / -1 (Fetch's)
    ):
        box = spaces.Box(-np.inf, np.inf, (dims,), np.float64)
        self.observation_space = spaces.Dict({"observation": box, "achieved_goal": box, "desired_goal": box})
        self.action_space = spaces.Box(-1.0, 1.0, (dims,), np.float32)
        self.dims = dims
        self.distance_threshold, self.terminate_on_success, self.speed = distance_threshold, terminate_on_success, speed
        self.terminate_at_step, self.steps, self.success_key = terminate_at_step, 0, success_key
        self.vectorised, self.pays_on_success = vectorised, pays_on_success

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        distance = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
        if not self.vectorised:  # a mistake users make: one reward for the whole batch
            distance = distance.max()
        reached = (distance <= self.distance_threshold).astype(np.float32)
        return reached if self.pays_on_success else reached - 1.0

    def compute_terminated(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> bool:
        """gymnasium-robotics' GoalEnv API: herkit reads from it whether the env ends episodes on success."""
        return self.terminate_on_success and bool(self._reached(achieved_goal, desired_goal))

    def _reached(self, achieved_goal: np.ndarray, desired_goal: np.ndarray) -> bool:
        return float(np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal))) <= self.distance_threshold

    def _obs(self) -> dict[str, np.ndarray]:
        return {"observation": self.pos.copy(), "achieved_goal": self.pos.copy(), "desired_goal": self.goal.copy()}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        self.pos, self.goal = self.np_random.uniform(-1, 1, self.dims), self.np_random.uniform(-1, 1, self.dims)
        self.steps = 0
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        self.pos = np.clip(self.pos + self.speed * np.clip(action, -1, 1), -1.5, 1.5)
        reward = float(self.compute_reward(self.pos, self.goal, None))
        success = self._reached(self.pos, self.goal)
        self.steps += 1
        terminated = (self.terminate_on_success and success) or self.steps == self.terminate_at_step
        info = {self.success_key: float(success)} if self.success_key else {"distance": -reward}
        return self._obs(), reward, terminated, False, info


class WrongKeysEnv(PointGoalEnv):
    """Declares the goal keys in its observation space but returns others from reset: one line, too."""

    def _obs(self) -> dict[str, np.ndarray]:
        return {"observation": self.pos.copy(), "goal": self.goal.copy()}


class NotAGoalEnv(gym.Env):
    """A plain Box observation: herkit must refuse it with one line."""

    observation_space = spaces.Box(-1.0, 1.0, (3,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        return np.zeros(3, np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        return np.zeros(3, np.float32), 0.0, False, False, {}


gym.register("PointGoal-v0", entry_point=PointGoalEnv, max_episode_steps=20)
gym.register("PointGoalEndsOnSuccess-v0", entry_point=PointGoalEnv, max_episode_steps=20,
             kwargs={"terminate_on_success": True})  # fmt: skip
# PointMaze's rewards (1 once, on reaching the goal, which ends the episode) on the point env:
gym.register("PointGoalPaysOnSuccess-v0", entry_point=PointGoalEnv, max_episode_steps=50,
             kwargs={"terminate_on_success": True, "pays_on_success": True, "speed": 0.1})  # fmt: skip
gym.register("NotAGoal-v0", entry_point=NotAGoalEnv, max_episode_steps=20)
gym.register("WrongKeys-v0", entry_point=WrongKeysEnv, max_episode_steps=20)


class BitFlipEnv(gym.Env):
    """Bit flipping (the HER paper's first task) with a continuous action: each step flips the bit whose
    action component is largest, if that component is above 0 (else nothing, so that a policy can stay
    where the goal is); reward -1 until the bits equal the goal's, all of them. With ``state_twice`` the
    observation holds the bits twice: what SB3's MultiInputPolicy feeds its nets on BitFlip (every key:
    achieved goal, desired goal, observation), where herkit takes the observation and the desired goal."""

    def __init__(self, bits: int = 8, state_twice: bool = False):
        box = spaces.Box(0.0, 1.0, (bits,), np.float64)
        obs_box = spaces.Box(0.0, 1.0, (2 * bits if state_twice else bits,), np.float64)
        self.observation_space = spaces.Dict({"observation": obs_box, "achieved_goal": box, "desired_goal": box})
        self.action_space = spaces.Box(-1.0, 1.0, (bits,), np.float32)
        self.bits, self.state_twice = bits, state_twice

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        equal = np.all(np.abs(np.asarray(achieved_goal) - np.asarray(desired_goal)) < 0.5, axis=-1)
        return -(~equal).astype(np.float32)

    def _obs(self) -> dict[str, np.ndarray]:
        observation = np.concatenate([self.state, self.state]) if self.state_twice else self.state.copy()
        return {"observation": observation, "achieved_goal": self.state.copy(), "desired_goal": self.goal.copy()}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        self.state = self.np_random.integers(0, 2, self.bits).astype(np.float64)
        self.goal = self.np_random.integers(0, 2, self.bits).astype(np.float64)
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        bit = int(np.argmax(action))
        if action[bit] > 0:
            self.state[bit] = 1.0 - self.state[bit]
        reward = float(self.compute_reward(self.state, self.goal, None))
        return self._obs(), reward, False, False, {"is_success": float(reward == 0.0)}


# The generality benchmark's own envs (benchmarks/generality.py): a point mass in 3-D that takes 10-30
# steps to reach its goal, and 8 bits to flip in 16 steps.
gym.register("PointMass-v0", entry_point=PointGoalEnv, max_episode_steps=50, kwargs={"dims": 3, "speed": 0.1})
gym.register("BitFlip-v0", entry_point=BitFlipEnv, max_episode_steps=16, kwargs={"bits": 8})
gym.register(
    "BitFlipStateTwice-v0", entry_point=BitFlipEnv, max_episode_steps=16, kwargs={"bits": 8, "state_twice": True}
)


def make_point_goal(**kwargs: Any) -> gym.Env:
    """An env factory nobody registered, for ``herkit.train(env=make_point_goal)``: the env with its time limit."""
    return gym.wrappers.TimeLimit(PointGoalEnv(**kwargs), max_episode_steps=20)


class FaultyPointEnv(PointGoalEnv):
    """PointGoalEnv that goes wrong at step ``at`` of its second episode, as the fault matrix needs:
    ``nan_obs`` / ``inf_goal`` (a NaN observation, an inf achieved goal), ``shape`` (an observation
    one longer), ``reward`` (a step reward that disagrees with compute_reward)."""

    def __init__(self, fault: str = "nan_obs", at: int = 5, **kwargs: Any):
        super().__init__(**kwargs)
        self.fault, self.at, self.episodes = fault, at, 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        self.episodes += 1
        return super().reset(seed=seed, options=options)

    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = super().step(action)
        if self.episodes == 2 and self.steps == self.at:
            if self.fault == "nan_obs":
                obs["observation"] = np.array([np.nan, 0.0])
            elif self.fault == "inf_goal":
                obs["achieved_goal"] = np.array([np.inf, 0.0])
            elif self.fault == "shape":
                obs["observation"] = np.zeros(3)
            elif self.fault == "reward":
                reward = reward + 0.5
        return obs, reward, terminated, truncated, info


gym.register("FaultyPoint-v0", entry_point=FaultyPointEnv, max_episode_steps=20)
