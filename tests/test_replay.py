import numpy as np
import pytest

from herkit.replay import ReplayBuffer
from tests.conftest import tagged_episodes, toy_reward


def ids(buf):
    return buf.data["obs"][: len(buf), 0, 0].tolist()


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
    assert len(other) == 3 and other.next_index == buf.next_index
    a = buf.sample(64, "future", 0.8, toy_reward, np.random.default_rng(5))
    b = other.sample(64, "future", 0.8, toy_reward, np.random.default_rng(5))
    assert np.array_equal(a.goal, b.goal) and np.array_equal(a.obs, b.obs)


def test_million_transition_buffer_holds_20000_episodes_in_float32_without_padding():
    from herkit.envs import EnvSpec

    push = EnvSpec("FetchPush-v4", 25, 3, 4, 1.0, 50)
    buf = ReplayBuffer(push, 1_000_000)
    assert buf.capacity == 20_000
    # per episode: obs and achieved goals T + 1 rows, desired goals and actions T rows, 4 bytes each
    per_episode = 4 * (51 * 25 + 51 * 3 + 50 * 3 + 50 * 4)
    assert sum(v.nbytes for v in buf.data.values()) == 20_000 * per_episode  # 142.6 MB
    assert all(v.dtype == np.float32 for v in buf.data.values())
