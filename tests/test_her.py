import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from herkit.data.her import as_rows, relabel_indices, sample_transitions
from tests.conftest import tagged_episodes, toy_reward


def sample(episodes, strategy="future", prob=0.8, batch=4000, seed=0, n=None):
    """Sample from the first ``n`` episodes of an episode-major batch."""
    n = episodes["action"].shape[0] if n is None else n
    rows = as_rows({k: v[:n] for k, v in episodes.items()})
    return sample_transitions(rows, batch, strategy, prob, toy_reward, np.random.default_rng(seed))


def test_future_goals_come_from_same_episode_after_t():
    eps = tagged_episodes(7, 10)
    tr = sample(eps, prob=1.0)
    assert tr.is_relabelled.all()
    assert np.array_equal(tr.goal[:, 0], tr.episode)  # same episode
    future = tr.goal[:, 1]
    assert (future >= tr.t + 1).all() and (future <= 10).all()  # indices t+1..T
    # every index in [t+1, T] occurs: for t = 0 all of 1..T
    assert set(future[tr.t == 0].astype(int)) == set(range(1, 11))
    assert set(future[tr.t == 9].astype(int)) == {10}


def test_transition_time_convention():
    eps = tagged_episodes(3, 6)
    tr = sample(eps, prob=0.0, batch=500)
    assert np.array_equal(tr.obs[:, 1], tr.t) and np.array_equal(tr.next_obs[:, 1], tr.t + 1)
    assert np.array_equal(tr.action[:, 0], tr.t)
    assert np.array_equal(tr.achieved_goal_next[:, 1], tr.t + 1)


def test_probability_zero_keeps_stored_goals_and_rewards():
    eps = tagged_episodes(5, 8)
    tr = sample(eps, prob=0.0)
    assert not tr.is_relabelled.any()
    assert np.all(tr.goal == -7.0)
    assert np.all(tr.reward == -1.0)  # the stored goals are never reached


def test_probability_one_relabels_every_sample():
    tr = sample(tagged_episodes(5, 8), prob=1.0)
    assert tr.is_relabelled.all() and np.all(tr.goal[:, 2] == 1000.0)


@pytest.mark.parametrize("prob", [0.2, 0.5, 0.8])
def test_relabelled_share_matches_probability(prob):
    n = 20000
    tr = sample(tagged_episodes(5, 8), prob=prob, batch=n)
    share = tr.is_relabelled.mean()
    assert abs(share - prob) < 4 * np.sqrt(prob * (1 - prob) / n)
    # a relabelled goal is an achieved goal, a kept one the desired goal
    assert np.all(tr.goal[tr.is_relabelled, 2] == 1000.0) and np.all(tr.goal[~tr.is_relabelled] == -7.0)


def test_rewards_equal_compute_reward_of_next_achieved_goal():
    tr = sample(tagged_episodes(5, 8), prob=0.8)
    assert np.array_equal(tr.reward, toy_reward(tr.achieved_goal_next, tr.goal))
    # relabelled with the goal at t+1 are exactly the successes
    hit = tr.is_relabelled & (tr.goal[:, 1] == tr.t + 1)
    assert np.array_equal(tr.reward == 0.0, hit)


def test_final_and_episode_strategies():
    eps = tagged_episodes(4, 9)
    final = sample(eps, "final", prob=1.0)
    assert np.all(final.goal[:, 1] == 9)
    episode = sample(eps, "episode", prob=1.0)
    assert episode.goal[:, 1].min() == 1 and episode.goal[:, 1].max() == 9
    assert np.array_equal(episode.goal[:, 0], episode.episode)


def test_futureactual_takes_half_the_relabelled_goals_from_stored_desired_goals():
    eps = tagged_episodes(8, 10)
    eps["desired_goal"][:, :, 0] = np.arange(8)[:, None] + 100.0  # a distinct real goal per episode
    tr = sample(eps, "futureactual", prob=1.0, batch=20_000, seed=5)
    achieved = tr.goal[:, 2] == 1000.0
    assert tr.is_relabelled.all() and achieved.mean() == pytest.approx(0.5, abs=0.02)
    future = tr.goal[achieved, 1]
    assert (future >= tr.t[achieved] + 1).all() and np.array_equal(tr.goal[achieved, 0], tr.episode[achieved])
    desired = tr.goal[~achieved]
    assert np.all(desired[:, 1:] == -7.0)  # real goals of the buffer ...
    source = desired[:, 0] - 100.0
    assert (
        set(source.astype(int)) == set(range(8)) and (source != tr.episode[~achieved]).mean() > 0.8
    )  # ... of any episode
    assert np.array_equal(tr.reward, toy_reward(tr.achieved_goal_next, tr.goal))
    assert sample(eps, "futureactual", prob=0.0).is_relabelled.sum() == 0


def test_strategy_none_never_relabels():
    tr = sample(tagged_episodes(4, 9), "none", prob=1.0)
    assert not tr.is_relabelled.any() and np.all(tr.goal == -7.0)


def test_samples_only_stored_episodes():
    tr = sample(tagged_episodes(10, 5), prob=1.0, n=3)
    assert tr.episode.max() <= 2 and np.all(tr.goal[:, 0] <= 2)


def test_sampling_is_deterministic_given_rng():
    eps = tagged_episodes(6, 7)
    a, b = sample(eps, seed=3), sample(eps, seed=3)
    assert np.array_equal(a.goal, b.goal) and np.array_equal(a.reward, b.reward)


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 6),
    horizon=st.integers(1, 12),
    batch=st.integers(1, 300),
    prob=st.floats(0.0, 1.0),
    strategy=st.sampled_from(["future", "futureactual", "final", "episode", "none"]),
    seed=st.integers(0, 2**32 - 1),
)
def test_sampler_properties(n, horizon, batch, prob, strategy, seed):
    eps = tagged_episodes(n, horizon)
    tr = sample(eps, strategy, prob, batch, seed)
    assert tr.goal.shape == (batch, 3) and tr.reward.shape == (batch,)
    assert ((tr.t >= 0) & (tr.t < horizon)).all()
    assert np.all(tr.goal[~tr.is_relabelled] == -7.0)  # kept: the stored desired goal
    # relabelled with an achieved goal (futureactual: the others get stored desired goals)
    relabelled = tr.is_relabelled & (tr.goal[:, 2] == 1000.0)
    if strategy != "futureactual":
        assert np.array_equal(relabelled, tr.is_relabelled)
    assert np.all(tr.goal[tr.is_relabelled & ~relabelled] == -7.0)
    assert np.array_equal(tr.goal[relabelled, 0], tr.episode[relabelled])
    idx = tr.goal[relabelled, 1]
    assert ((idx >= 1) & (idx <= horizon)).all()
    if strategy in ("future", "futureactual"):
        assert (idx >= tr.t[relabelled] + 1).all()
    assert np.array_equal(tr.reward, toy_reward(tr.achieved_goal_next, tr.goal))


@pytest.mark.parametrize("t0", [0, 3, 7, 9])
def test_future_index_is_uniform_over_the_remaining_steps(t0):
    """Each of t+1..T equally often (a chi-square-style bound on every count), not only within range."""
    horizon, n = 10, 40_000
    idx = relabel_indices(np.full(n, t0), horizon, "future", np.random.default_rng(t0))
    counts = np.bincount(idx, minlength=horizon + 1)
    assert counts[: t0 + 1].sum() == 0  # never the current step or before
    k = horizon - t0
    expected = n / k
    assert np.all(np.abs(counts[t0 + 1 :] - expected) < 5 * np.sqrt(expected * (1 - 1 / k)) + 1e-9)


def test_future_goals_through_the_sampler_are_uniform_per_t():
    tr = sample(tagged_episodes(4, 10), prob=1.0, batch=60_000, seed=11)
    offset = tr.goal[:, 1].astype(int) - tr.t  # 1..T-t
    for t0 in (0, 5):
        counts = np.bincount(offset[tr.t == t0], minlength=11)[1 : 11 - t0]
        assert counts.min() > 0.8 * counts.mean() and counts.max() < 1.2 * counts.mean()


@given(t=st.lists(st.integers(0, 49), min_size=1, max_size=50), seed=st.integers(0, 1000))
def test_future_indices_in_range(t, seed):
    t = np.asarray(t)
    idx = relabel_indices(t, 50, "future", np.random.default_rng(seed))
    assert ((idx >= t + 1) & (idx <= 50)).all()
