"""Env pools and episode collection, shared by training, testing and evaluation.

Every env steps a whole batch of episodes in lock-step, with one batched policy
call per step across all envs (an overlapped collection acts in the workers, on
a batch of the same shape). With ``processes > 0`` the envs live in worker
processes (a minimal pipe protocol); a worker that dies is detected and named.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection, wait
from typing import Any, Protocol

import numpy as np

from herkit.agents.exploration import ActFn, Exploration, PolicySampling, explore_rows
from herkit.core import faults
from herkit.core.envs import EnvSpec, make_env
from herkit.core.errors import FaultError
from herkit.core.spec import success_of
from herkit.core.timing import Timers
from herkit.data.episodes import EpisodeBatch

Seeds = Sequence[int] | np.ndarray
# obs, reward, terminated, truncated, success (spec.success_of): one row per env
StepResult = tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, np.ndarray]


class WorkerError(FaultError):
    """A rollout worker process died or raised, or an env failed in step()."""


class EnvDataError(WorkerError):
    """An env returned data that must not reach the buffer: NaN or inf, a changed shape, a reward that
    disagrees with its compute_reward."""


def _stack(observations: Sequence[dict[str, Any]]) -> dict[str, np.ndarray]:
    return {k: np.stack([np.asarray(o[k], np.float32) for o in observations]) for k in observations[0]}


class Stepper(Protocol):
    """What run_episodes needs: a batch of envs reset and stepped in lock-step."""

    n_envs: int

    def reset(self, seeds: Seeds) -> dict[str, np.ndarray]: ...

    def step(self, actions: np.ndarray, active: np.ndarray | None = None) -> StepResult: ...


class _Envs:
    """A list of envs stepped in this process. Every step is checked before anything stores it: an
    env that raises, an observation of another shape or with a NaN or inf, a reward that disagrees with
    the env's own ``compute_reward`` (the goal-env invariant HER relies on) is a WorkerError naming the
    env, the seed of its episode, the step and the key, and nothing of that step is kept."""

    def __init__(self, env_id: str, n: int, fast_obs: bool, kwargs: dict[str, Any], first: int = 0) -> None:
        """``first``: the pool-wide index of this list's first env (a worker process holds a slice)."""
        self.env_id, self.first = env_id, first
        self.envs = [make_env(env_id, kwargs, fast_obs=fast_obs) for _ in range(n)]
        self.n_envs = n
        self._last: list[tuple[Any, ...]] = []  # each env's last step, repeated while it is not stepped
        self.seeds: list[int] = [0] * n
        self.t = 0
        self.shapes: dict[str, tuple[int, ...]] = {}

    def reset(self, seeds: Seeds) -> dict[str, np.ndarray]:
        self.seeds, self.t = [int(s) for s in seeds], 0
        observations = [env.reset(seed=int(s))[0] for env, s in zip(self.envs, seeds, strict=True)]
        self.shapes = {k: np.shape(v) for k, v in observations[0].items()}
        for i, o in enumerate(observations):
            self._check(i, o)
        return _stack(observations)

    def _where(self, i: int) -> str:
        return f"{self.env_id} (env {self.first + i}, episode seed {self.seeds[i]}) at step {self.t}"

    def _check(self, i: int, obs: dict[str, Any], reward: Any = None, info: Any = None) -> None:
        for key, shape in self.shapes.items():
            value = np.asarray(obs.get(key)) if isinstance(obs, dict) and key in obs else None
            if value is None or value.shape != shape:
                got = "no such key" if value is None else f"shape {value.shape}"
                raise EnvDataError(f"{self._where(i)}: observation[{key!r}] has {got}, not {shape} as at reset")
            if value.dtype.kind in "fc" and not np.isfinite(value).all():
                raise EnvDataError(f"{self._where(i)}: observation[{key!r}] holds NaN or inf: {value.tolist()}")
        if reward is None:
            return
        if not np.isfinite(reward):
            raise EnvDataError(f"{self._where(i)}: the reward is {reward}")
        env: Any = self.envs[i].unwrapped
        recomputed = float(np.asarray(env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)))
        if not np.isclose(recomputed, float(reward), rtol=1e-5, atol=1e-6):
            raise EnvDataError(
                f"{self._where(i)}: step() returned reward {float(reward)} but compute_reward(achieved_goal, "
                f"desired_goal, info) gives {recomputed}; HER relabels with compute_reward, so they must agree"
            )

    def step(self, actions: np.ndarray, active: np.ndarray | None = None) -> StepResult:
        """Step the envs; with ``active``, only those (an env whose episode ended is not stepped again:
        its row repeats its last observation, with reward 0)."""
        self.t += 1
        results = []
        for i, (env, a) in enumerate(zip(self.envs, actions, strict=True)):
            if active is not None and not active[i]:
                results.append(self._last[i])
                continue
            try:
                faults.point("env.step")
                result = env.step(a)
            except Exception as exc:  # the env's own failure: say which env and episode
                text = f"{type(exc).__name__}: {exc}".splitlines()[0]
                raise WorkerError(f"{self._where(i)}: step() raised {text}") from None
            self._check(i, result[0], result[1], result[4])
            results.append(result)
        self._last = [(r[0], 0.0, False, False, r[4]) for r in results]
        obs = _stack([r[0] for r in results])
        reward = np.asarray([r[1] for r in results], np.float32)
        terminated = np.asarray([r[2] for r in results], bool)
        truncated = np.asarray([r[3] for r in results], bool)
        success = np.asarray([success_of(r[4]) for r in results], np.float32)
        return obs, reward, terminated, truncated, success

    def close(self) -> None:
        for env in self.envs:
            env.close()


def _map_tensors(state: Any, fn: Callable[[Any], Any], kind: type) -> Any:
    if isinstance(state, dict):
        return {k: _map_tensors(v, fn, kind) for k, v in state.items()}
    return fn(state) if isinstance(state, kind) else state


def _collect_in_worker(envs: _Envs, cache: dict[str, Any], data: tuple[Any, ...]) -> EpisodeBatch:
    """Run exploring episodes with the policy the parent sent (the ``overlap`` mode)."""
    import torch

    from herkit.agents.policy import Policy
    from herkit.core.envs import env_spec

    arrays, seeds, explore_seeds, exploration, total = data
    policy_state = _map_tensors(arrays, torch.from_numpy, np.ndarray)
    if "policy" not in cache:
        torch.set_num_threads(1)  # the learner has the other cores
        cache["policy"] = Policy.from_state_dict(policy_state)
        cache["spec"] = env_spec(envs.envs[0])
    policy = cache["policy"]
    policy.actor.load_state_dict(policy_state["actor"])
    policy.normalizer.load_state_dict(policy_state["normalizer"])
    act = explore_rows(policy, exploration, explore_seeds, envs.first, total)
    return run_episodes(envs, cache["spec"], act, seeds)


def _worker_main(conn: Connection, env_id: str, n: int, fast_obs: bool, kwargs: dict[str, Any], first: int) -> None:
    # Ctrl-C goes to the whole process group; the parent decides what to do.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        envs = _Envs(env_id, n, fast_obs, kwargs, first)  # a MODULE:ID env imports its module here too
        cache: dict[str, Any] = {}
        conn.send(("ok", None))
        while True:
            cmd, data = conn.recv()
            if cmd == "reset":
                conn.send(("ok", envs.reset(data)))
            elif cmd == "step":
                conn.send(("ok", envs.step(*data)))
            elif cmd == "collect":
                conn.send(("ok", _collect_in_worker(envs, cache, data)))
            elif cmd == "close":
                envs.close()
                conn.send(("ok", None))
                return
    except (EOFError, BrokenPipeError):
        return
    except Exception as exc:  # report to the parent instead of dying silently
        conn.send(("error", f"{type(exc).__name__}: {exc}"))


class EnvPool:
    """``n_envs`` envs, stepped in this process or split over ``processes`` workers."""

    def __init__(
        self,
        env_id: str,
        n_envs: int,
        processes: int = 0,
        timeout_s: float = 120.0,
        fast_obs: bool = True,
        kwargs: dict[str, Any] | None = None,
    ) -> None:
        """``kwargs``: the env's gym.make keyword arguments."""
        self.env_id, self.n_envs, self.timeout_s = env_id, n_envs, timeout_s
        self.local: _Envs | None = None
        self.procs: list[mp.process.BaseProcess] = []
        self.conns: list[Connection] = []
        self.shares: list[slice] = []  # each worker's envs
        if processes <= 0:
            self.local = _Envs(env_id, n_envs, fast_obs, dict(kwargs or {}))
            return
        # as slices of the pool's envs: computed once, used at every step
        bounds = np.cumsum([0, *(len(s) for s in np.array_split(np.arange(n_envs), min(processes, n_envs)))])
        self.shares = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
        ctx = mp.get_context("spawn")  # no fork of a process holding torch threads
        try:
            for share in self.shares:
                parent, child = ctx.Pipe()
                args = (child, env_id, share.stop - share.start, fast_obs, dict(kwargs or {}), share.start)
                proc = ctx.Process(target=_worker_main, args=args, daemon=True)
                proc.start()
                child.close()
                self.procs.append(proc)
                self.conns.append(parent)
            for i in range(len(self.procs)):
                self._receive(i)
        except BaseException:  # a worker that failed to start: the others must not outlive the pool
            self.close()
            raise

    def _receive(self, i: int) -> Any:
        conn, proc = self.conns[i], self.procs[i]
        ready = wait([conn, proc.sentinel], timeout=self.timeout_s)
        if conn in ready:
            try:
                status, payload = conn.recv()
            except (EOFError, ConnectionResetError):
                status, payload = "dead", None
            if status == "ok":
                return payload
            if status == "error":
                raise WorkerError(f"rollout worker {i} (pid {proc.pid}) failed: {payload}")
        if not ready:
            raise WorkerError(f"rollout worker {i} (pid {proc.pid}) did not answer within {self.timeout_s:.0f} s")
        proc.join(timeout=1.0)
        code = proc.exitcode
        how = f"killed by signal {signal.Signals(-code).name}" if code is not None and code < 0 else f"exit code {code}"
        raise WorkerError(f"rollout worker {i} (pid {proc.pid}) died ({how})")

    def _broadcast(self, cmd: str, data: Sequence[Any] | np.ndarray, parts: int = 1) -> list[Any]:
        """Send each worker its envs' share of ``data`` (of each of ``parts`` sequences if more than one)."""
        for conn, share in zip(self.conns, self.shares, strict=True):
            message = data[share] if parts == 1 else tuple(None if d is None else d[share] for d in data)
            try:
                conn.send((cmd, message))
            except (BrokenPipeError, ConnectionResetError):
                pass  # _receive names the dead worker
        return [self._receive(i) for i in range(len(self.conns))]

    def collect_start(
        self,
        policy_state: dict[str, Any],
        seeds: np.ndarray,
        explore_seeds: np.ndarray,
        exploration: Exploration | PolicySampling,
    ) -> None:
        """Start one exploring episode per env in the workers, acting with ``policy_state``; returns at once.
        ``seeds`` and ``explore_seeds`` hold one value per env (its reset, and its exploration stream)."""
        if not self.conns:
            raise RuntimeError("collect_start needs worker processes (processes > 0)")
        import torch

        # Plain arrays, not tensors: torch pickles tensors for multiprocessing through shared memory,
        # and the learner would then change the weights under the workers' feet.
        arrays = _map_tensors(policy_state, lambda t: t.detach().cpu().numpy().copy(), torch.Tensor)
        for conn, share in zip(self.conns, self.shares, strict=True):
            try:
                conn.send(("collect", (arrays, seeds[share], explore_seeds[share], exploration, self.n_envs)))
            except (BrokenPipeError, ConnectionResetError):
                pass  # collect_wait names the dead worker

    def collect_wait(self) -> EpisodeBatch:
        """The episodes started by :meth:`collect_start`, in env order."""
        parts: list[EpisodeBatch] = [self._receive(i) for i in range(len(self.conns))]
        episodes = {k: np.concatenate([p.episodes[k] for p in parts]) for k in parts[0].episodes}
        return EpisodeBatch(
            episodes, np.concatenate([p.success for p in parts]), np.concatenate([p.returns for p in parts])
        )

    def reset(self, seeds: Seeds) -> dict[str, np.ndarray]:
        if self.local is not None:
            return self.local.reset(seeds)
        parts = self._broadcast("reset", list(seeds))
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def step(self, actions: np.ndarray, active: np.ndarray | None = None) -> StepResult:
        if self.local is not None:
            return self.local.step(actions, active)
        parts = self._broadcast("step", (actions, active), parts=2)
        obs = {k: np.concatenate([p[0][k] for p in parts]) for k in parts[0][0]}
        return obs, *(np.concatenate([p[j] for p in parts]) for j in (1, 2, 3, 4))  # type: ignore[return-value]

    def close(self) -> None:
        if self.local is not None:
            self.local.close()
        for conn, proc in zip(self.conns, self.procs, strict=True):
            try:
                if proc.is_alive():
                    conn.send(("close", None))
            except (BrokenPipeError, ConnectionResetError, OSError):
                pass
        for proc in self.procs:
            proc.join(timeout=2.0)
            if proc.is_alive():
                proc.kill()
        self.procs, self.conns = [], []

    def __enter__(self) -> EnvPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# Where cores are scarce, the envs split over them only when each process gets this many: each step
# costs a pipe round trip with its data, and on 2 cores 4 envs split in two stepped 1.14x
# slower than in one process, 8 envs 0.84-0.87x and 16 0.71x (benchmarks/rollout_bench.py).
MIN_ENVS_PER_PROCESS = 4


def default_rollout_processes(
    setting: int | None, workers: int, overlap: bool, cores: int, envs: int, spawnable: bool = True
) -> int:
    """How many processes step the ``envs`` rollout envs: ``setting`` if given; with overlap (which
    needs them) one per worker up to the cores the learner leaves free; else 0 (the learner's own) for
    an env that a spawned process cannot make (``spawnable`` False: a factory in ``__main__``); else one
    per worker when there are several and the cores outnumber them. Otherwise the envs split over the
    cores when each process gets at least MIN_ENVS_PER_PROCESS of them (a 4-worker Fetch run's 8 envs
    on 2 cores: 2 processes), else 0: with fewer envs a process the pipe round trips cost more than
    stepping in parallel gains (docs/performance.md). The episodes are the same either way.
    """
    if setting is not None:
        return setting
    if overlap:  # the learner keeps a core; the workers share the others
        return min(workers, max(1, cores - 1))
    if not spawnable:
        return 0
    if 1 < workers < cores:
        return workers
    split = min(cores, envs // MIN_ENVS_PER_PROCESS)
    return split if split > 1 else 0


def run_episodes(
    pool: Stepper,
    spec: EnvSpec,
    act: ActFn,
    seeds: Seeds,
    exploration: Exploration | None = None,
    rng: np.random.Generator | None = None,
    on_step: Callable[[dict[str, np.ndarray]], None] | None = None,
    timers: Timers | None = None,
) -> EpisodeBatch:
    """Run one episode in every env of the pool, up to ``spec.horizon`` steps each.

    An episode that the env ends early (terminated, or truncated by the env itself) keeps its own
    length: ``episodes["lengths"]``; ``episodes["terminated"]`` says whether the env terminated it.
    Its rows after its end repeat its last observation, and its actions there are zeros. ``timers``
    (optional) accumulates seconds under "env" (reset, step) and "policy".
    """
    timers = timers if timers is not None else Timers()
    n, horizon = pool.n_envs, spec.horizon
    obs = np.empty((n, horizon + 1, spec.obs_dim), np.float32)
    achieved = np.empty((n, horizon + 1, spec.goal_dim), np.float32)
    desired = np.empty((n, horizon, spec.goal_dim), np.float32)
    actions = np.empty((n, horizon, spec.action_dim), np.float32)
    returns = np.zeros(n, np.float32)
    lengths = np.full(n, horizon, np.int64)
    ended = np.zeros(n, bool)
    terminated_at_end = np.zeros(n, bool)
    final_success = np.zeros(n, np.float32)
    with timers("env"):
        o = pool.reset(seeds)
    obs[:, 0], achieved[:, 0] = o["observation"], o["achieved_goal"]
    active: np.ndarray | None = None  # all envs step until one ends early (never, for Fetch)
    for t in range(horizon):
        desired[:, t] = o["desired_goal"]
        with timers("policy"):
            a = act(o["observation"], o["desired_goal"])
            if exploration is not None:
                assert rng is not None
                a = exploration(a, rng)
        actions[:, t] = a
        with timers("env"):
            o, reward, terminated, truncated, success = pool.step(a, active)
        obs[:, t + 1], achieved[:, t + 1] = o["observation"], o["achieved_goal"]
        running = ~ended
        returns += np.where(running, reward, 0.0).astype(np.float32)
        final_success = np.where(running, success, final_success).astype(np.float32)
        if on_step is not None:
            on_step(o)
        stop = running & (terminated | truncated) if t < horizon - 1 else np.zeros(n, bool)
        if stop.any():
            lengths[stop], terminated_at_end[stop] = t + 1, terminated[stop]
            ended |= stop
            active = ~ended
            if ended.all():
                obs[:, t + 2 :], achieved[:, t + 2 :] = obs[:, t + 1 : t + 2], achieved[:, t + 1 : t + 2]
                desired[:, t + 1 :] = desired[:, t : t + 1]  # the actions there: zeroed below
                break
    terminated_at_end |= ~ended & terminated  # ended by the env exactly at the time limit
    actions[np.arange(horizon) >= lengths[:, None]] = 0.0  # after an episode's end: zeros, however the others ran
    episodes: dict[str, np.ndarray] = {"obs": obs, "achieved_goal": achieved, "desired_goal": desired}
    episodes.update(action=actions, lengths=lengths, terminated=terminated_at_end)
    return EpisodeBatch(episodes=episodes, success=final_success, returns=returns)


def run_many(
    pool: EnvPool,
    spec: EnvSpec,
    act: ActFn,
    n_episodes: int,
    rng: np.random.Generator,
    timers: Timers | None = None,
) -> EpisodeBatch:
    """Deterministic episodes in rounds of ``pool.n_envs``; extras of the last round are dropped."""
    batches: list[EpisodeBatch] = []
    while sum(b.success.shape[0] for b in batches) < n_episodes:
        if batches:
            faults.point("test.round")
        seeds = rng.integers(0, 2**31 - 1, size=pool.n_envs)
        batches.append(run_episodes(pool, spec, act, seeds, timers=timers))
    episodes = {k: np.concatenate([b.episodes[k] for b in batches])[:n_episodes] for k in batches[0].episodes}
    success = np.concatenate([b.success for b in batches])[:n_episodes]
    returns = np.concatenate([b.returns for b in batches])[:n_episodes]
    return EpisodeBatch(episodes, success, returns)
