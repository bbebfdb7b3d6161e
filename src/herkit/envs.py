"""Making goal envs and checking they have the goal-env API herkit relies on."""

from __future__ import annotations

import contextlib
import difflib
import io
import os
from typing import Any

import gymnasium as gym
import numpy as np

from herkit.errors import HerkitError
from herkit.spec import EnvSpec, RewardFn

FETCH_IDS = ("FetchReach-v4", "FetchPush-v4", "FetchSlide-v4", "FetchPickAndPlace-v4")
GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")


class EnvError(HerkitError, ValueError):
    """The env id is unknown or the env lacks the goal-env API (a user-facing error)."""


_registered = False


def register_envs() -> None:
    """Register gymnasium-robotics' envs once (importing it is what registers them)."""
    global _registered
    if _registered:
        return
    # MuJoCo picks an OpenGL backend on import of its rendering module; offscreen EGL
    # works headless with Mesa, GLFW needs a display.
    os.environ.setdefault("MUJOCO_GL", "egl")
    # gymnasium-robotics prints a notice about Adroit envs on import; it is not ours to show.
    with contextlib.redirect_stderr(io.StringIO()):
        import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    _registered = True


def make_env(env_id: str, render_mode: str | None = None, fast_obs: bool = False, **kwargs: Any) -> gym.Env[Any, Any]:
    """Make an env by id, or raise EnvError naming the Fetch ids or what API is missing.

    ``fast_obs`` wraps gymnasium-robotics' Fetch envs in :class:`herkit.fast_fetch.FastFetchObservations`
    (bitwise-equal observations, faster); other envs are returned as they are. ``kwargs`` go to
    ``gym.make``.
    """
    register_envs()
    if env_id not in gym.registry:
        close = difflib.get_close_matches(env_id, list(gym.registry), n=1)
        hint = f" (did you mean {close[0]}?)" if close else ""
        raise EnvError(f"unknown env id {env_id!r}{hint}; the Fetch tasks are {', '.join(FETCH_IDS)}")
    try:
        env = gym.make(env_id, render_mode=render_mode, **kwargs) if render_mode else gym.make(env_id, **kwargs)
    except Exception as exc:  # gym.make raises many kinds for broken installs
        raise EnvError(f"cannot make {env_id}: {type(exc).__name__}: {exc}".splitlines()[0]) from None
    check_goal_env(env, env_id)
    if fast_obs:
        from herkit.fast_fetch import FastFetchObservations, supports

        if supports(env):
            env = FastFetchObservations(env)
    return env


def check_goal_env(env: gym.Env[Any, Any], env_id: str) -> None:
    space = env.observation_space
    if not isinstance(space, gym.spaces.Dict) or any(k not in space.spaces for k in GOAL_KEYS):
        env.close()
        raise EnvError(
            f"{env_id} is not a goal env: herkit needs a Dict observation with keys "
            f"{', '.join(GOAL_KEYS)} and a vectorised compute_reward (got {type(space).__name__})"
        )
    if not callable(getattr(env.unwrapped, "compute_reward", None)):
        env.close()
        raise EnvError(f"{env_id} is not a goal env: it has no compute_reward(achieved_goal, desired_goal, info)")
    if not isinstance(env.action_space, gym.spaces.Box):
        env.close()
        raise EnvError(f"{env_id} has a {type(env.action_space).__name__} action space; herkit needs a Box")
    if env.spec is None or env.spec.max_episode_steps is None:
        env.close()
        raise EnvError(f"{env_id} has no max_episode_steps; herkit needs fixed-length episodes")


def env_spec(env: gym.Env[Any, Any]) -> EnvSpec:
    space = env.observation_space
    assert isinstance(space, gym.spaces.Dict) and env.spec is not None
    action_space = env.action_space
    assert isinstance(action_space, gym.spaces.Box)
    high = np.asarray(action_space.high, dtype=np.float64)
    if not np.allclose(high, -np.asarray(action_space.low)) or not np.allclose(high, high.flat[0]):
        raise EnvError(f"{env.spec.id}: herkit needs a symmetric action box with one bound, got {action_space}")
    return EnvSpec(
        env_id=env.spec.id,
        obs_dim=int(np.prod(space["observation"].shape or (0,))),
        goal_dim=int(np.prod(space["desired_goal"].shape or (0,))),
        action_dim=int(np.prod(action_space.shape or (0,))),
        max_action=float(high.flat[0]),
        horizon=int(env.spec.max_episode_steps or 0),
    )


def reward_function(env: gym.Env[Any, Any]) -> RewardFn:
    """The env's vectorised reward, to hand to the HER sampler (the buffer never holds an env)."""
    return env.unwrapped.compute_reward  # type: ignore[attr-defined,no-any-return]


def probe(env_id: str) -> tuple[EnvSpec, RewardFn]:
    """Spec and reward function of an env id (raises EnvError on bad ids)."""
    env = make_env(env_id)
    return env_spec(env), reward_function(env)
