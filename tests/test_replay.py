import dataclasses

import numpy as np
import pytest

from herkit.data.replay import ReplayBuffer
from tests.conftest import tagged_episodes, toy_reward


def ids(buf):
    """The tag (obs[0, 0]) of each live episode, by slot."""
    slots = sorted(buf._live_slots().tolist())
    return [float(buf.data["obs"][buf.start[k], 0]) for k in slots]


def offset(eps, k):
    out = {key: v.copy() for key, v in eps.items()}
    out["obs"][:, :, 0] += k
    return out


def test_fifo_wrap_around(spec):
    buf = ReplayBuffer(spec, size_transitions=4 * spec.horizon)  # 4 episodes
    rng = np.random.default_rng(0)
    buf.store(offset(tagged_episodes(3, 5), 0), rng)  # 0 1 2
    assert len(buf) == 3 and ids(buf) == [0, 1, 2]
    buf.store(offset(tagged_episodes(3, 5), 10), rng)  # 10 11 12 -> slots 3, 0, 1
    assert len(buf) == 4 and ids(buf) == [11, 12, 2, 10]
    buf.store(offset(tagged_episodes(2, 5), 20), rng)  # slots 2, 3
    assert ids(buf) == [11, 12, 20, 21]


def test_store_more_than_capacity_keeps_newest(spec):
    buf = ReplayBuffer(spec, size_transitions=2 * spec.horizon)
    buf.store(offset(tagged_episodes(5, 5), 0), np.random.default_rng(0))
    assert sorted(ids(buf)) == [3, 4]


def test_random_overwrite_fills_then_replaces(spec):
    buf = ReplayBuffer(spec, size_transitions=4 * spec.horizon, overwrite="random")
    rng = np.random.default_rng(0)
    buf.store(offset(tagged_episodes(4, 5), 0), rng)
    assert ids(buf) == [0, 1, 2, 3]
    buf.store(offset(tagged_episodes(1, 5), 50), rng)
    assert len(buf) == 4 and 50 in ids(buf) and len(set(ids(buf)) & {0, 1, 2, 3}) == 3


def test_shape_mismatch_is_refused(spec):
    buf = ReplayBuffer(spec, 100)
    bad = tagged_episodes(1, 6)
    with pytest.raises(ValueError, match="shape"):
        buf.store(bad, np.random.default_rng(0))


def test_snapshot_round_trip(spec):
    buf = ReplayBuffer(spec, 50)
    buf.store(tagged_episodes(3, 5), np.random.default_rng(0))
    other = ReplayBuffer(spec, 50)
    other.load_state_arrays(buf.state_arrays())
    assert len(other) == 3 and other.write_row == buf.write_row
    a = buf.sample(64, "future", 0.8, toy_reward, np.random.default_rng(5))
    b = other.sample(64, "future", 0.8, toy_reward, np.random.default_rng(5))
    assert np.array_equal(a.goal, b.goal) and np.array_equal(a.obs, b.obs)


def test_million_transition_buffer_holds_20000_full_episodes_in_float32():
    from herkit.core.envs import EnvSpec

    push = EnvSpec("FetchPush-v4", 25, 3, 4, 1.0, 50)
    buf = ReplayBuffer(push, 1_000_000)
    assert buf.capacity == 20_000
    # per episode T + 1 rows of obs, achieved goal, desired goal and action (the last two use T), 4 bytes each
    per_episode = 4 * 51 * (25 + 3 + 3 + 4)
    assert sum(v.nbytes for v in buf.data.values()) == 20_000 * per_episode  # 142.8 MB
    assert buf.n_slots == 20_000 and buf.start.nbytes + buf.length.nbytes < 400_000
    assert all(v.dtype == np.float32 for v in buf.data.values())


def short(eps, lengths):
    return {**eps, "lengths": np.asarray(lengths), "terminated": np.ones(len(lengths), bool)}


def test_variable_length_episodes_take_their_own_rows_and_sample_within_themselves(spec):
    spec = dataclasses.replace(spec, ends_on_success=True)
    buf = ReplayBuffer(spec, size_transitions=10 * spec.horizon)
    buf.store(short(tagged_episodes(3, 5), [3, 5, 1]), np.random.default_rng(0))
    view = buf.episodes()
    assert view.starts.tolist() == [0, 4, 10] and view.lengths.tolist() == [3, 5, 1]
    assert buf.write_row == 12 and buf.n_transitions_stored == 9  # T_i + 1 rows each, no padding
    tr = buf.sample(30_000, "future", 1.0, toy_reward, np.random.default_rng(1))
    length = view.lengths[tr.episode]
    assert (tr.t < length).all() and (tr.goal[:, 1] >= tr.t + 1).all() and (tr.goal[:, 1] <= length).all()
    # transitions are uniform: an episode is drawn in proportion to its length (3 : 5 : 1)
    share = np.bincount(tr.episode, minlength=3) / len(tr.episode)
    np.testing.assert_allclose(share, [3 / 9, 5 / 9, 1 / 9], atol=0.01)
    # 'future' stays uniform over t + 1 .. T_i within each episode: in a short one too (not drawn up to
    # the time limit and clipped to the episode's end, which would pile goals on its last step)
    for episode, length in ((0, 3), (1, 5)):
        at_0 = (tr.episode == episode) & (tr.t == 0)
        counts = np.bincount(tr.goal[at_0, 1].astype(int), minlength=length + 1)[1:]
        assert len(counts) == length and counts.min() > 0.85 * counts.mean()
    # all relabelled (prob 1): terminal where the new goal is reached (first-visit success), since this
    # env ends episodes; the env's own termination belongs to the goal it had
    assert np.array_equal(tr.terminal, tr.goal[:, 1] == tr.t + 1)
    assert np.array_equal(tr.obs[:, 1], tr.t) and np.array_equal(tr.next_obs[:, 1], tr.t + 1)
    real = buf.sample(3000, "future", 0.0, toy_reward, np.random.default_rng(2))  # the episodes' own goals
    assert np.array_equal(real.terminal, real.t + 1 == view.lengths[real.episode])


def test_relabelled_goals_are_terminal_only_in_an_env_that_ends_on_success(spec):
    """An env that ends episodes otherwise (at a fixed step, on failure) keeps bootstrapping through a
    relabelled goal; only the episode's own termination, with its own goal, is terminal."""
    buf = ReplayBuffer(spec, size_transitions=10 * spec.horizon)  # ends_on_success False
    buf.store(short(tagged_episodes(3, 5), [3, 5, 1]), np.random.default_rng(0))
    view = buf.episodes()
    tr = buf.sample(5000, "future", 0.5, toy_reward, np.random.default_rng(1))
    own = ~tr.is_relabelled
    assert not tr.terminal[tr.is_relabelled].any() and tr.is_relabelled.any()
    assert np.array_equal(tr.terminal[own], (tr.t + 1 == view.lengths[tr.episode])[own])


def test_variable_length_fifo_evicts_the_oldest_and_keeps_memory_near_the_steps(spec):
    buf = ReplayBuffer(spec, size_transitions=4 * spec.horizon)  # 4 x 6 = 24 rows
    rng = np.random.default_rng(0)
    for k in range(12):
        buf.store(short(offset(tagged_episodes(1, 5), 10 * k), [1 + k % 3]), rng)  # lengths 1, 2, 3, 1, ...
    view = buf.episodes()
    tags = [float(buf.data["obs"][s, 0]) for s in view.starts]
    assert tags == sorted(tags) and tags[-1] == 110.0  # oldest first, the newest kept
    assert sum(view.lengths + 1) <= buf.n_rows and len(buf) > 4  # short episodes: more of them fit
    rows = view.starts[:, None] + np.arange(4)
    assert len(set(rows[view.lengths[:, None] + 1 > np.arange(4)].tolist())) == sum(view.lengths + 1)  # no overlap


def test_random_overwrite_refuses_short_episodes(spec):
    buf = ReplayBuffer(spec, 100, overwrite="random")
    with pytest.raises(ValueError, match="random needs full-length episodes"):
        buf.store(short(tagged_episodes(1, 5), [2]), np.random.default_rng(0))


def test_snapshot_of_the_episode_major_buffer_loads(spec):
    """Checkpoints written before variable-length episodes: (n, T + 1, dim) arrays."""
    eps = tagged_episodes(3, 5)
    old = {k: eps[k] for k in ("obs", "achieved_goal", "desired_goal", "action")}
    old["counters"] = np.asarray([3, 3, 15], np.int64)
    buf = ReplayBuffer(spec, 50)
    buf.load_state_arrays(old)
    assert len(buf) == 3 and buf.write_row == 18
    fresh = ReplayBuffer(spec, 50)
    fresh.store(eps, np.random.default_rng(0))
    a = buf.sample(64, "future", 0.8, toy_reward, np.random.default_rng(5))
    b = fresh.sample(64, "future", 0.8, toy_reward, np.random.default_rng(5))
    assert np.array_equal(a.goal, b.goal) and np.array_equal(a.obs, b.obs) and np.array_equal(a.action, b.action)


def test_wrapping_evicts_the_oldest_episodes_left_at_the_end_of_the_rows(spec):
    buf = ReplayBuffer(spec, size_transitions=4 * spec.horizon)  # 24 rows
    rng = np.random.default_rng(0)
    lengths = [2] * 8 + [4] * 5
    for k, n in enumerate(lengths):
        buf.store(short(offset(tagged_episodes(1, 5), 10 * k), [n]), rng)
    view = buf.episodes()
    tags = [float(buf.data["obs"][s, 0]) for s in view.starts]
    # 8 x 3 rows fill the 24; then 5-row episodes evict the oldest at the front, and at the wrap the
    # one left at the end (70) goes before the front (80) is reused: the newest four, oldest first
    assert tags == [90.0, 100.0, 110.0, 120.0]
    for start, n, tag in zip(view.starts, view.lengths, tags):  # rows intact
        assert np.array_equal(buf.data["obs"][start : start + n + 1, 0], tag + np.zeros(n + 1))
        assert np.array_equal(buf.data["obs"][start : start + n + 1, 1], np.arange(n + 1))


def test_full_length_draws_are_an_episode_then_a_step_as_baselines(spec):
    buf = ReplayBuffer(spec, size_transitions=10 * spec.horizon)
    buf.store(tagged_episodes(6, 5), np.random.default_rng(0))
    tr = buf.sample(500, "future", 0.8, toy_reward, np.random.default_rng(7))
    rng = np.random.default_rng(7)
    assert np.array_equal(tr.episode, rng.integers(0, 6, size=500))
    assert np.array_equal(tr.t, rng.integers(0, 5, size=500))
    assert np.array_equal(tr.is_relabelled, rng.random(500) < 0.8)


def test_snapshot_of_a_wrapped_variable_length_buffer_round_trips(spec):
    buf = ReplayBuffer(spec, size_transitions=4 * spec.horizon)
    rng = np.random.default_rng(0)
    for k in range(15):  # wraps the rows several times; short episodes grow the slot table
        eps = short(offset(tagged_episodes(1, 5), 10 * k), [1 + k % 5])
        eps["terminated"] = np.array([k % 2 == 0])
        buf.store(eps, rng)
    assert buf.n_slots > 4
    other = ReplayBuffer(spec, size_transitions=4 * spec.horizon)
    other.load_state_arrays(buf.state_arrays())
    a, b = buf.episodes(), other.episodes()
    for key in ("starts", "lengths", "terminated"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key
    ta = buf.sample(200, "future", 0.5, toy_reward, np.random.default_rng(3))
    tb = other.sample(200, "future", 0.5, toy_reward, np.random.default_rng(3))
    assert (
        np.array_equal(ta.obs, tb.obs) and np.array_equal(ta.goal, tb.goal) and np.array_equal(ta.terminal, tb.terminal)
    )


def test_a_full_episode_major_snapshot_keeps_its_fifo_order(spec):
    eps = offset(tagged_episodes(4, 5), 0)
    old = {k: eps[k] for k in ("obs", "achieved_goal", "desired_goal", "action")}
    old["counters"] = np.asarray([4, 1, 30], np.int64)  # full, the oldest in slot 1
    buf = ReplayBuffer(spec, size_transitions=4 * spec.horizon)
    buf.load_state_arrays(old)
    buf.store(offset(tagged_episodes(1, 5), 50), np.random.default_rng(0))
    assert ids(buf) == [0.0, 50.0, 2.0, 3.0]  # the new episode replaced the oldest, as the old buffer would
    empty = {k: v[:0] for k, v in old.items() if k != "counters"}
    empty["counters"] = np.asarray([0, 0, 0], np.int64)
    ReplayBuffer(spec, 100).load_state_arrays(empty)  # an empty old snapshot loads too
