"""Making goal envs and checking they have the goal-env API herkit relies on."""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import importlib
import io
import json
import os
import sys
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from herkit.core.errors import HerkitError
from herkit.core.spec import EnvSpec, RewardFn, success_key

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


def _defined_in(entry_point: Any, module: str) -> bool:
    """Whether a registry entry point (a "module:attr" string or a callable) lives in ``module``."""
    where = entry_point.split(":")[0] if isinstance(entry_point, str) else getattr(entry_point, "__module__", "")
    return bool(where) and (where == module or where.startswith(module + "."))


def made_in_this_process_only(env_id: str) -> bool:
    """Whether ``env_id`` names an env that a fresh (spawned) process cannot make: one whose factory or
    registration lives in ``__main__`` (a notebook, a script's top level)."""
    if env_id.split(":")[0] == "__main__":
        return True
    spec = gym.registry.get(env_id)
    return spec is not None and _defined_in(spec.entry_point, "__main__")


def _import_env_module(env_id: str) -> str:
    """For Gymnasium's ``module:EnvId`` syntax, import the module (which registers the env); return the id."""
    if ":" not in env_id:
        return env_id
    module, _, name = env_id.partition(":")
    try:
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as missing:
            # `herkit` (the console script) does not put the current directory on sys.path, as
            # `python -m` would: a module in the directory the user runs herkit from is found too.
            here = os.getcwd()
            if missing.name != module.split(".")[0] or here in sys.path:
                raise
            sys.path.insert(0, here)
            importlib.import_module(module)
    except Exception as exc:  # ImportError, or whatever the module raises while it imports
        hint = (
            " (install it, or run herkit where it is, or put it on PYTHONPATH)" if isinstance(exc, ImportError) else ""
        )
        raise EnvError(f"cannot import module {module!r} for env {env_id!r}: {_first_line(exc)}{hint}") from None
    if name in gym.registry:
        return name
    factory = _attribute(sys.modules[module], name)
    if callable(factory):  # MODULE:FACTORY, a callable that returns the env (herkit.train(env=factory))
        return register_factory(factory, env_id)
    mine = sorted(k for k, v in gym.registry.items() if _defined_in(v.entry_point, module))
    listed = f"it registers {', '.join(mine)}" if mine else "it registers no env"
    hint = (
        "; an env factory defined in __main__ (a notebook) exists in its own process only"
        if module == "__main__"
        else ""
    )
    raise EnvError(f"module {module!r} does not register {name!r} ({listed}), nor defines it as an env factory{hint}")


def _attribute(obj: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        obj = getattr(obj, part, None)
    return obj


def factory_id(factory: Callable[..., Any]) -> str:
    """The id a run records for an env factory: ``module:qualname``."""
    module, name = getattr(factory, "__module__", None), getattr(factory, "__qualname__", None)
    if not module or not name or "<" in name:
        raise EnvError(
            f"an env factory must be a named function or class (module:qualname), not {factory!r}: "
            "define it with def at the top of a module"
        )
    return f"{module}:{name}"


def register_factory(factory: Callable[..., Any], env_id: str | None = None) -> str:
    """Register an env factory (a callable returning a goal env with its time limit) with Gymnasium
    under ``module:qualname``, so that ``make_env`` and a run's config name it like any env id."""
    env_id = env_id or factory_id(factory)
    existing = gym.registry.get(env_id)
    if existing is None or existing.entry_point is not factory:
        gym.registry.pop(env_id, None)
        gym.register(env_id, entry_point=factory)
    return env_id


def check_env_id(env_id: str) -> str:
    """The registered id behind ``env_id`` (importing a ``module:`` first), or EnvError saying why not."""
    register_envs()
    if env_id in gym.registry:  # an env factory registered in this process (herkit.train(env=factory))
        return env_id
    name = _import_env_module(env_id)
    if name not in gym.registry:
        close = difflib.get_close_matches(name, list(gym.registry), n=1)
        hint = f" (did you mean {close[0]}?)" if close else ""
        raise EnvError(
            f"unknown env id {env_id!r}{hint}; the Fetch tasks are {', '.join(FETCH_IDS)}, and an env of your "
            "own package is MODULE:ID (the module registers it on import)"
        )
    return name


def make_env(
    env_id: str,
    kwargs: dict[str, Any] | None = None,
    render_mode: str | None = None,
    fast_obs: bool = False,
) -> gym.Env[Any, Any]:
    """Make an env by id (or Gymnasium's ``module:EnvId``) with ``gym.make`` keyword arguments, or raise
    EnvError naming what is wrong: an unknown id, a module that does not import or register it,
    arguments the env rejects, a missing piece of the goal-env API.

    ``fast_obs`` wraps gymnasium-robotics' Fetch envs in :class:`herkit.core.fast_fetch.FastFetchObservations`
    (bitwise-equal observations, faster); other envs are returned as they are.
    """
    name = check_env_id(env_id)
    kwargs = dict(kwargs or {})
    if render_mode:
        kwargs["render_mode"] = render_mode
    try:
        # A factory's id is module:qualname, which gym.make would read as MODULE:ID: give it the entry.
        env = gym.make(gym.registry[name] if ":" in name else name, **kwargs)
    except Exception as exc:  # gym.make raises many kinds: bad kwargs, broken installs
        raise EnvError(f"cannot make {env_id}{_with_kwargs(kwargs)}: {_first_line(exc)}") from None
    check_goal_env(env, env_id)
    if fast_obs:
        from herkit.core.fast_fetch import FastFetchObservations, supports

        if supports(env):
            env = FastFetchObservations(env)
    return env


def _with_kwargs(kwargs: dict[str, Any]) -> str:
    return f" with env kwargs {json.dumps(kwargs, default=repr)}" if kwargs else ""


def _first_line(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}".splitlines()[0]


def check_goal_env(env: gym.Env[Any, Any], env_id: str) -> None:
    space = env.observation_space
    if not isinstance(space, gym.spaces.Dict) or any(k not in space.spaces for k in GOAL_KEYS):
        env.close()
        got = (
            f"its keys are {', '.join(map(str, space.spaces))}"
            if isinstance(space, gym.spaces.Dict)
            else f"got {type(space).__name__}"
        )
        raise EnvError(
            f"{env_id} is not a goal env: herkit needs a Dict observation with keys "
            f"{', '.join(GOAL_KEYS)} and a vectorised compute_reward ({got})"
        )
    if not callable(getattr(env.unwrapped, "compute_reward", None)):
        env.close()
        raise EnvError(f"{env_id} is not a goal env: it has no compute_reward(achieved_goal, desired_goal, info)")
    if not isinstance(env.action_space, gym.spaces.Box):
        env.close()
        raise EnvError(f"{env_id} has a {type(env.action_space).__name__} action space; herkit needs a Box")
    if env.spec is None or env.spec.max_episode_steps is None:
        env.close()
        raise EnvError(f"{env_id} has no max_episode_steps; herkit needs a time limit (episodes may end earlier)")


def env_spec(env: gym.Env[Any, Any], env_id: str | None = None, kwargs: dict[str, Any] | None = None) -> EnvSpec:
    """The spec of a made env; ``env_id`` and ``kwargs`` as given to :func:`make_env` (so that other
    processes, eval and resume make the same env again)."""
    space = env.observation_space
    assert isinstance(space, gym.spaces.Dict) and env.spec is not None
    action_space = env.action_space
    assert isinstance(action_space, gym.spaces.Box)
    high = np.asarray(action_space.high, dtype=np.float64)
    if not np.allclose(high, -np.asarray(action_space.low)) or not np.allclose(high, high.flat[0]):
        raise EnvError(f"{env.spec.id}: herkit needs a symmetric action box with one bound, got {action_space}")
    return EnvSpec(
        env_id=env_id or env.spec.id,
        obs_dim=int(np.prod(space["observation"].shape or (0,))),
        goal_dim=int(np.prod(space["desired_goal"].shape or (0,))),
        action_dim=int(np.prod(action_space.shape or (0,))),
        max_action=float(high.flat[0]),
        horizon=int(env.spec.max_episode_steps or 0),
        env_kwargs=dict(kwargs or {}),
    )


def reward_function(env: gym.Env[Any, Any]) -> RewardFn:
    """The env's vectorised reward, to hand to the HER sampler (the buffer never holds an env)."""
    return env.unwrapped.compute_reward  # type: ignore[attr-defined,no-any-return]


def reward_range(env: gym.Env[Any, Any], reward_fn: RewardFn, resets: int = 5) -> tuple[float, float]:
    """The sparse reward's two values, from the reward of goals reached (achieved == desired) and of
    the envs' own starting states (a goal not reached): Fetch (-1, 0), PointMaze (0, 1)."""
    values = []
    for seed in range(resets):
        obs, _ = env.reset(seed=seed)
        goal = np.asarray(obs["desired_goal"])[None]
        values += [reward_fn(goal, goal, None), reward_fn(np.asarray(obs["achieved_goal"])[None], goal, None)]
    flat = np.concatenate([np.asarray(v, np.float64).reshape(-1) for v in values])
    return float(flat.min()) + 0.0, float(flat.max()) + 0.0  # + 0.0: no negative zero


def check_success_info(env: gym.Env[Any, Any], env_id: str) -> None:
    """EnvError unless a step's info reports success under one of :data:`herkit.core.spec.SUCCESS_KEYS`
    (herkit's success rates, test episodes and demos read it; without it they would all be 0)."""
    env.reset(seed=0)
    info = env.step(np.zeros(env.action_space.shape, env.action_space.dtype))[-1]
    if success_key(info) is None:
        keys = ", ".join(sorted(map(str, info))) or "none"
        raise EnvError(
            f"{env_id} does not say when its goal is reached: herkit needs info['is_success'] (or "
            f"info['success']) from step(), and its info has {keys}"
        )


def check_vectorised_reward(obs: dict[str, Any], reward_fn: RewardFn, env_id: str) -> None:
    """EnvError unless ``compute_reward`` takes batches of goals (HER relabels whole batches at once);
    ``obs``: one observation of the env."""
    achieved = np.stack([np.asarray(obs["achieved_goal"])] * 2)
    desired = np.stack([np.asarray(obs["desired_goal"])] * 2)
    try:
        rewards = np.asarray(reward_fn(achieved, desired, None), np.float64)
    except Exception as exc:
        raise EnvError(
            f"{env_id}: compute_reward(achieved_goal, desired_goal, None) failed on a batch of 2 goals of shape "
            f"{achieved.shape}: {type(exc).__name__}: {exc}".splitlines()[0]
        ) from None
    if rewards.size != 2:
        raise EnvError(
            f"{env_id}: compute_reward must be vectorised: for goals of shape {achieved.shape} it returned "
            f"shape {rewards.shape}, not (2,)"
        )


def ends_on_success(env: gym.Env[Any, Any], obs: dict[str, Any]) -> bool:
    """Whether the env ends an episode when its goal is reached: gymnasium-robotics' GoalEnv API has
    ``compute_terminated(achieved_goal, desired_goal, info)`` (False for Fetch and the Shadow Hand,
    true at the goal for PointMaze with continuing_task=False); an env without it is taken not to.
    ``obs``: one observation of the env, whose goal is taken as reached."""
    compute_terminated = getattr(env.unwrapped, "compute_terminated", None)
    if not callable(compute_terminated):
        return False
    goal = np.asarray(obs["desired_goal"])
    try:
        return bool(compute_terminated(goal, goal.copy(), {}))
    except Exception:  # a compute_terminated that needs more of info than it gets here
        return False


def probe(env_id: str, kwargs: dict[str, Any] | None = None) -> tuple[EnvSpec, RewardFn]:
    """Spec and reward function of an env id and its kwargs (raises EnvError on bad ids or kwargs, or
    an env that does not report success)."""
    env = make_env(env_id, kwargs)
    try:
        reward_fn = reward_function(env)
        obs, _ = env.reset(seed=0)
        if not isinstance(obs, dict) or any(k not in obs for k in GOAL_KEYS):
            got = ", ".join(map(str, obs)) if isinstance(obs, dict) else type(obs).__name__
            raise EnvError(f"{env_id}: reset() returned an observation without {', '.join(GOAL_KEYS)} (it has {got})")
        check_vectorised_reward(obs, reward_fn, env_id)
        ends = ends_on_success(env, obs)
        check_success_info(env, env_id)
        spec = env_spec(env, env_id, kwargs)
        spec = dataclasses.replace(spec, reward_range=reward_range(env, reward_fn), ends_on_success=ends)
    except EnvError:
        raise
    except Exception as exc:  # the env fails on its first reset or step: kwargs it takes but cannot use
        raise EnvError(
            f"{env_id}{_with_kwargs(dict(kwargs or {}))} failed when first reset and stepped: {_first_line(exc)}"
        ) from None
    finally:
        env.close()
    return spec, reward_fn
