import os
import signal
import time

import numpy as np
import pytest

from herkit.agents.exploration import Exploration, PolicySampling, RowStreams, explore_rows
from herkit.core.envs import EnvError, env_spec, make_env, probe
from herkit.data.replay import ReplayBuffer
from herkit.runtime.rollout import EnvPool, WorkerError, run_episodes


def random_act(spec, seed=0):
    rng = np.random.default_rng(seed)
    return lambda obs, goal: rng.uniform(-1, 1, (obs.shape[0], spec.action_dim)).astype(np.float32)


def test_episode_arrays_follow_the_time_convention():
    spec, _ = probe("FetchReach-v4")
    env = make_env("FetchReach-v4")
    with EnvPool("FetchReach-v4", 2) as pool:
        batch = run_episodes(pool, spec, random_act(spec), seeds=[11, 12])
    ep = batch.episodes
    assert ep["obs"].shape == (2, 51, 10) and ep["achieved_goal"].shape == (2, 51, 3)
    assert ep["desired_goal"].shape == (2, 50, 3) and ep["action"].shape == (2, 50, 4)
    # replay episode 0 in a fresh env: obs[t + 1] is what step(action[t]) returned
    obs, _ = env.reset(seed=11)
    assert np.allclose(obs["observation"], ep["obs"][0, 0])
    for t in range(50):
        obs, reward, *_ = env.step(ep["action"][0, t])
        assert np.allclose(obs["observation"], ep["obs"][0, t + 1], atol=1e-6)
        assert np.allclose(obs["achieved_goal"], ep["achieved_goal"][0, t + 1], atol=1e-6)
    returns = env.unwrapped.compute_reward(ep["achieved_goal"][0, 1:], ep["desired_goal"][0], None).sum()
    assert batch.returns[0] == pytest.approx(returns)


class ScriptedPool:
    """Envs whose steps follow a script (one row per env): success, terminated, truncated at each step;
    an env not active stays where it is, as EnvPool's."""

    def __init__(self, spec, success, terminated, truncated):
        self.spec, self.n_envs = spec, len(success)
        self.script = [np.asarray(x) for x in (success, terminated, truncated)]
        self.t = np.zeros(self.n_envs, int)

    def _obs(self):
        s, t = self.spec, self.t.astype(np.float32)[:, None]
        goal = np.zeros((self.n_envs, s.goal_dim), np.float32)
        return {"observation": t.repeat(s.obs_dim, 1), "achieved_goal": t.repeat(s.goal_dim, 1), "desired_goal": goal}

    def reset(self, seeds):
        self.t[:] = 0
        return self._obs()

    def step(self, actions, active=None):
        rows = np.arange(self.n_envs)
        success, terminated, truncated = (x[rows, self.t] for x in self.script)
        self.t += 1 if active is None else active
        return self._obs(), success - 1.0, terminated.astype(bool), truncated.astype(bool), success.astype(float)


def test_episode_ends_success_and_terminated_follow_the_env(spec):
    """Success is is_success at an episode's own last step (not at any step); an env's own early
    truncation ends the episode without making it terminal (it still bootstraps); termination does."""
    success = [[0, 1, 0, 0, 0], [0, 0, 1, 0, 0], [0, 1, 0, 0, 0], [0, 0, 0, 0, 1]]
    terminated = [[0, 0, 0, 0, 0], [0, 0, 0, 0, 0], [0, 1, 0, 0, 0], [0, 0, 0, 0, 1]]
    truncated = [[0, 0, 0, 0, 0], [0, 0, 1, 0, 0], [0, 0, 0, 0, 0], [0, 0, 0, 0, 0]]
    pool = ScriptedPool(spec, success, terminated, truncated)
    batch = run_episodes(pool, spec, random_act(spec), seeds=[0, 1, 2, 3])
    assert batch.episodes["lengths"].tolist() == [5, 3, 2, 5]
    assert batch.episodes["terminated"].tolist() == [False, False, True, True]
    assert batch.success.tolist() == [0.0, 1.0, 1.0, 1.0]  # env 0 passed its goal at step 2 and left it
    assert batch.returns.tolist() == [-4.0, -2.0, -1.0, -4.0]
    obs = batch.episodes["obs"][:, :, 0]  # rows after an episode's end repeat its last observation
    assert obs[1].tolist() == [0, 1, 2, 3, 3, 3] and obs[2].tolist() == [0, 1, 2, 2, 2, 2]
    moved = np.abs(batch.episodes["action"]).sum(axis=2) > 0  # and their actions are zeros
    assert moved.tolist() == [[True] * 5, [True] * 3 + [False] * 2, [True] * 2 + [False] * 3, [True] * 5]


def test_stored_rewards_equal_compute_reward():
    """The GoalEnv invariant for every stored transition, with and without relabelling."""
    spec, reward_fn = probe("FetchReach-v4")
    env = make_env("FetchReach-v4")
    with EnvPool("FetchReach-v4", 3) as pool:
        batch = run_episodes(
            pool, spec, random_act(spec), [1, 2, 3], Exploration(0.2, 0.3, 1.0), np.random.default_rng(0)
        )
    buf = ReplayBuffer(spec, 10_000)
    buf.store(batch.episodes, np.random.default_rng(0))
    for prob in (0.0, 0.8):
        tr = buf.sample(2000, "future", prob, reward_fn, np.random.default_rng(1))
        expected = env.unwrapped.compute_reward(tr.achieved_goal_next, tr.goal, None)
        assert np.array_equal(tr.reward, expected.astype(np.float32))
    assert (tr.reward == 0).any()  # relabelling produced successes to learn from


def test_exploration_noise_and_random_actions():
    explore = Exploration(noise_eps=0.2, random_eps=0.3, max_action=1.0)
    rng = np.random.default_rng(0)
    out = explore(np.zeros((20000, 4), np.float32), rng)
    assert out.min() >= -1 and out.max() <= 1
    uniform = (np.abs(out) > 0.8).any(axis=1)  # Gaussian 0.2 noise almost never exceeds 0.8 on any of 4 dims
    assert 0.3 * (1 - 0.8**4) * 0.9 < uniform.mean() < 0.3 * (1 - 0.8**4) * 1.1 + 0.01
    none = Exploration(0.0, 0.0, 1.0)(np.full((5, 4), 0.5, np.float32), rng)
    assert np.array_equal(none, np.full((5, 4), 0.5))


def _policy(env_id, stochastic, seed=0):
    import torch

    from herkit.agents.networks import Actor, GaussianActor
    from herkit.agents.normalizer import InputNormalizer
    from herkit.agents.policy import Policy

    spec, _ = probe(env_id)
    torch.manual_seed(seed)
    kind = GaussianActor if stochastic else Actor
    actor = kind(spec.obs_dim + spec.goal_dim, spec.action_dim, 16, 2, spec.max_action).eval()
    normalizer = InputNormalizer(spec.obs_dim, spec.goal_dim, 200.0, 0.01, 5.0)
    return Policy(actor, normalizer, spec, torch.device("cpu"))


@pytest.mark.parametrize("stochastic", [False, True], ids=["noise", "sample"])
def test_exploring_rows_does_not_depend_on_how_the_envs_are_split(stochastic):
    policy = _policy("FetchPush-v4", stochastic)
    spec = policy.spec
    exploration = PolicySampling() if stochastic else Exploration(0.2, 0.3, 1.0)
    seeds = [3, 4, 5, 6]
    whole = explore_rows(policy, exploration, seeds, 0, 4)
    halves = explore_rows(policy, exploration, seeds[:2], 0, 4), explore_rows(policy, exploration, seeds[2:], 2, 4)
    quarter = explore_rows(policy, exploration, seeds[1:2], 1, 4)
    rng = np.random.default_rng(0)
    for _ in range(5):  # step after step: each env's stream goes on where it was
        obs, goal = rng.standard_normal((4, spec.obs_dim)), rng.standard_normal((4, spec.goal_dim))
        expected = whole(obs, goal)
        assert np.array_equal(np.concatenate([halves[0](obs[:2], goal[:2]), halves[1](obs[2:], goal[2:])]), expected)
        assert np.array_equal(quarter(obs[1:2], goal[1:2]), expected[1:2])
    assert not np.allclose(whole(obs, goal), policy.act(obs, goal), atol=1e-3)  # it explores
    if not stochastic:  # without noise: the batched policy.act of the whole pool, bit for bit
        still = Exploration(0.0, 0.0, 1.0)
        parts = [explore_rows(policy, still, seeds[i : i + 1], i, 4)(obs[i : i + 1], goal[i : i + 1]) for i in range(4)]
        assert np.array_equal(np.concatenate(parts), policy.act(obs, goal))
    with pytest.raises(ValueError, match="4 envs, the step has 3 rows"):
        whole(obs[:3], goal[:3])
    with pytest.raises(ValueError, match="not in a pool of 4"):
        explore_rows(policy, exploration, seeds[:2], 3, 4)
    with pytest.raises(ValueError, match="one row per stream"):
        RowStreams([np.random.default_rng(0)] * 4).standard_normal((3, 2))


@pytest.mark.parametrize("stochastic", [False, True], ids=["noise", "sample"])
def test_overlapped_collection_is_the_same_on_one_or_two_processes(stochastic):
    """--overlap-rollouts explores in the rollout processes: one stream per env (not per process), so
    a run's data do not depend on how many processes the machine's cores gave it."""
    policy = _policy("FetchReach-v4", stochastic)
    exploration = PolicySampling() if stochastic else Exploration(0.2, 0.3, 1.0)
    seeds, explore_seeds = np.array([5, 6, 7, 8]), np.array([11, 12, 13, 14])
    batches = []
    for processes, explore in ((1, explore_seeds), (2, explore_seeds), (4, explore_seeds), (2, explore_seeds + 1)):
        with EnvPool("FetchReach-v4", 4, processes=processes) as pool:
            pool.collect_start(policy.state_dict(), seeds, explore, exploration)
            batches.append(pool.collect_wait())
    a, *same, other = batches
    for b in same:
        for key in a.episodes:
            assert np.array_equal(a.episodes[key], b.episodes[key]), key
        assert np.array_equal(a.returns, b.returns) and np.array_equal(a.success, b.success)
    assert not np.array_equal(a.episodes["action"], other.episodes["action"])  # the explore seeds are used
    first = policy.act(a.episodes["obs"][:, 0], a.episodes["desired_goal"][:, 0])
    assert not np.allclose(a.episodes["action"][:, 0], first, atol=1e-3)  # they explored


def test_process_pool_matches_local_pool():
    spec, _ = probe("FetchReach-v4")
    act = lambda o, g: np.tile(np.array([[0.5, -0.2, 0.1, 0.0]], np.float32), (o.shape[0], 1))  # noqa: E731
    with EnvPool("FetchReach-v4", 4) as local, EnvPool("FetchReach-v4", 4, processes=2) as procs:
        a = run_episodes(local, spec, act, [5, 6, 7, 8])
        b = run_episodes(procs, spec, act, [5, 6, 7, 8])
    for key in a.episodes:
        assert np.array_equal(a.episodes[key], b.episodes[key])
    assert np.array_equal(a.success, b.success)


def test_killed_worker_is_named_quickly():
    spec, _ = probe("FetchReach-v4")
    pool = EnvPool("FetchReach-v4", 4, processes=2)
    try:
        pool.reset([1, 2, 3, 4])
        os.kill(pool.procs[1].pid, signal.SIGKILL)
        start = time.monotonic()
        with pytest.raises(WorkerError, match=r"rollout worker 1 \(pid \d+\) died \(killed by signal SIGKILL\)"):
            pool.step(np.zeros((4, 4), np.float32))
        assert time.monotonic() - start < 5
    finally:
        pool.close()


def test_unknown_and_non_goal_envs():
    with pytest.raises(EnvError, match="unknown env id 'FetchReach-v9'.*FetchPush-v4"):
        make_env("FetchReach-v9")
    with pytest.raises(EnvError, match="Pendulum-v1 is not a goal env"):
        make_env("Pendulum-v1")


def test_env_spec_of_fetch_tasks():
    assert env_spec(make_env("FetchPush-v4")) == probe("FetchPush-v4")[0]
    spec = probe("FetchPush-v4")[0]
    assert (spec.obs_dim, spec.goal_dim, spec.action_dim, spec.horizon, spec.max_action) == (25, 3, 4, 50, 1.0)


def test_policy_acts_on_one_thread_with_the_same_result():
    import torch

    from herkit.agents.networks import Actor
    from herkit.agents.normalizer import InputNormalizer
    from herkit.agents.policy import SINGLE_THREAD_BATCH, Policy

    spec, _ = probe("FetchPush-v4")
    torch.manual_seed(0)
    actor = Actor(spec.obs_dim + spec.goal_dim, spec.action_dim, 256, 3, spec.max_action).eval()
    normalizer = InputNormalizer(spec.obs_dim, spec.goal_dim, 200.0, 0.01, 5.0)
    rng = np.random.default_rng(0)
    normalizer.update(rng.standard_normal((100, spec.obs_dim)), rng.standard_normal((100, spec.goal_dim)))
    policy = Policy(actor, normalizer, spec, torch.device("cpu"))
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        for n in (1, 4, SINGLE_THREAD_BATCH, SINGLE_THREAD_BATCH + 1):
            obs, goal = rng.standard_normal((n, spec.obs_dim)), rng.standard_normal((n, spec.goal_dim))
            with torch.no_grad():
                expected = actor(torch.from_numpy(normalizer(obs, goal))).numpy()
            assert np.array_equal(policy.act(obs, goal), expected)  # bitwise: rollouts do not change
            assert torch.get_num_threads() == 2  # the learner's threads are restored
    finally:
        torch.set_num_threads(before)


def test_env_processes_default_follows_the_cores():
    from herkit.runtime.rollout import default_rollout_processes as env_processes

    # scarce cores: the envs split over them only with at least 4 envs a process
    assert env_processes(None, 4, False, cores=2, envs=8) == 2  # a 4-worker Fetch run on 2 cores
    assert env_processes(None, 4, False, cores=2, envs=16) == 2
    assert env_processes(None, 4, False, cores=2, envs=7) == 0  # 3 and 4 envs a process: the learner's own
    assert env_processes(None, 2, False, cores=2, envs=4) == 0
    assert env_processes(None, 8, False, cores=4, envs=16) == 4
    assert env_processes(None, 8, False, cores=4, envs=12) == 3
    assert env_processes(None, 1, False, cores=2, envs=8) == 2  # one worker with many envs splits too
    assert env_processes(None, 1, False, cores=1, envs=8) == 0  # one core: nothing to split over
    assert env_processes(None, 4, False, cores=16, envs=8) == 4  # spare cores: one process per worker
    assert env_processes(None, 1, False, cores=16, envs=2) == 0  # one worker, few envs: nothing gains from a pipe
    assert env_processes(None, 4, True, cores=2, envs=8) == 1  # overlap: the learner keeps a core
    assert env_processes(None, 4, True, cores=16, envs=8) == 4
    assert env_processes(3, 4, False, cores=2, envs=8) == 3
    assert env_processes(0, 4, False, cores=2, envs=8) == 0
    assert env_processes(None, 2, False, cores=16, envs=32) == 2  # spare cores: per worker, not per 4 envs
    assert env_processes(None, 4, False, cores=5, envs=8) == 4
    assert env_processes(None, 4, True, cores=1, envs=8) == 1  # overlap needs a process even on one core
    # an env only this process can make (a factory in __main__): the learner's own, whatever the cores
    assert env_processes(None, 4, False, cores=2, envs=8, spawnable=False) == 0
    assert env_processes(None, 4, False, cores=16, envs=8, spawnable=False) == 0
    assert env_processes(2, 4, False, cores=2, envs=8, spawnable=False) == 2  # as the user said


def test_envs_defined_in_main_are_made_in_this_process_only():
    import gymnasium as gym

    from herkit.core.envs import made_in_this_process_only, register_factory
    from tests.goal_envs import make_point_goal

    def factory():
        return make_point_goal()

    factory.__module__, factory.__qualname__ = "__main__", "notebook_factory"
    try:
        assert made_in_this_process_only(register_factory(factory)) is True  # __main__:notebook_factory
        gym.register("NotebookPoint-v0", entry_point=factory)
        assert made_in_this_process_only("NotebookPoint-v0") is True
        gym.register("NotebookPointByName-v0", entry_point="__main__:PointGoalEnv")
        assert made_in_this_process_only("NotebookPointByName-v0") is True
    finally:
        for name in ("__main__:notebook_factory", "NotebookPoint-v0", "NotebookPointByName-v0"):
            gym.registry.pop(name, None)
    assert made_in_this_process_only("FetchReach-v4") is False
    assert made_in_this_process_only("tests.goal_envs:PointGoal-v0") is False
    assert made_in_this_process_only(register_factory(make_point_goal)) is False  # tests.goal_envs:make_point_goal


def test_a_worker_names_the_failing_env_by_its_index_in_the_whole_pool():
    """Envs 2 and 3 live in worker 1 as its envs 0 and 1; the error must say env 2."""
    env_id = "tests.goal_envs:FaultyPoint-v0"
    with EnvPool(env_id, 4, processes=2, kwargs={"fault": "nan_obs", "at": 2}) as pool:
        pool.reset([10, 11, 12, 13])
        pool.step(np.zeros((4, 2), np.float32))
        pool.reset([20, 21, 22, 23])  # the second episode, where FaultyPoint goes wrong at step 2
        only_worker_1 = np.array([False, False, True, True])
        pool.step(np.zeros((4, 2), np.float32), only_worker_1)
        with pytest.raises(WorkerError, match=r"rollout worker 1 .*\(env 2, episode seed 22\) at step 2: "):
            pool.step(np.zeros((4, 2), np.float32), only_worker_1)


def test_a_pool_that_fails_to_start_leaves_no_worker_behind(monkeypatch):
    import multiprocessing as mp

    real = EnvPool._receive

    def second_fails(self, i):
        if i == 1:
            raise WorkerError("rollout worker 1 did not answer (injected)")
        return real(self, i)

    monkeypatch.setattr(EnvPool, "_receive", second_fails)
    before = set(mp.active_children())
    with pytest.raises(WorkerError, match="injected"):
        EnvPool("FetchReach-v4", 4, processes=2)
    assert set(mp.active_children()) <= before  # worker 0 started fine and was closed with the pool
