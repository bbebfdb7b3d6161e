"""The batch sampler: replay and demo rows, the demo mask, and the normaliser's view of the data."""

import numpy as np
import pytest
import torch

from herkit.agents.normalizer import InputNormalizer
from herkit.core.config import HerConfig
from herkit.core.spec import EnvSpec
from herkit.data.batches import BatchSampler
from herkit.data.replay import ReplayBuffer
from tests.conftest import tagged_episodes, toy_reward

SPEC = EnvSpec("Toy-v0", obs_dim=2, goal_dim=3, action_dim=2, max_action=1.0, horizon=10)


def sampler(her=None, demo_episodes=None, rows=64, demo_rows=0, demo_her=True, seed=0):
    her = her or HerConfig()
    normalizer = InputNormalizer(SPEC.obs_dim, SPEC.goal_dim, clip_obs=1e4, eps=0.01, clip_norm=1e9)
    demo_buffer = None
    if demo_episodes is not None:
        demo_buffer = ReplayBuffer(SPEC, 10_000)
        demo_buffer.store(demo_episodes, np.random.default_rng(0))
    return BatchSampler(
        ReplayBuffer(SPEC, 10_000), normalizer, her, toy_reward, np.random.default_rng(seed), torch.device("cpu"),
        rows=rows, demo_buffer=demo_buffer, demo_rows=demo_rows, demo_her=demo_her,
    )  # fmt: skip


def test_normaliser_goal_statistics_include_the_relabelled_goals():
    """Desired goals are -7, achieved goals have a 1000 in their last coordinate: with k = 4, 80% of
    the goals the normaliser sees are achieved ones (Baselines' normaliser sees HER samples)."""
    s = sampler()
    episodes = tagged_episodes(40, SPEC.horizon)
    s.store(episodes)
    assert s.normalizer.goal.count == 40 * SPEC.horizon  # T transitions per new episode
    share = (s.normalizer.goal.mean[2] + 7.0) / 1007.0
    assert share == pytest.approx(0.8, abs=0.05)
    plain = sampler(HerConfig(replay_strategy="none"))
    plain.store(episodes)
    assert plain.normalizer.goal.mean[2] == pytest.approx(-7.0)  # without HER: the desired goals only
    # observations: rows 0..T-1 of each episode (obs[:, 1] is the time index)
    assert s.normalizer.obs.mean[1] == pytest.approx(4.5, abs=0.3)


def test_batches_put_demo_rows_last_and_mark_exactly_them():
    demo = tagged_episodes(5, SPEC.horizon)
    demo["obs"][:, :, 0] = 777.0
    s = sampler(demo_episodes=demo, rows=48, demo_rows=16)
    s.store(tagged_episodes(6, SPEC.horizon))
    for _ in range(3):
        tr, is_demo = s.sample()
        assert tr.obs.shape[0] == 48 and is_demo.sum() == 16 and is_demo[-16:].all()
        assert np.array_equal(tr.obs[:, 0] == 777.0, is_demo)
    batch = s.next_batch()
    assert batch.inputs.shape == (48, 5) and batch.is_demo.dtype == torch.bool and int(batch.is_demo.sum()) == 16


def test_demo_her_switches_relabelling_of_demo_rows_only():
    demo = tagged_episodes(5, SPEC.horizon)
    s = sampler(HerConfig(replay_k=float("inf")), demo_episodes=demo, rows=400, demo_rows=200, demo_her=False)
    s.store(tagged_episodes(6, SPEC.horizon))
    tr, is_demo = s.sample()
    assert tr.is_relabelled[~is_demo].all() and not tr.is_relabelled[is_demo].any()


def test_tensor_batch_is_the_normalised_transitions():
    s = sampler(rows=32)
    s.store(tagged_episodes(6, SPEC.horizon))
    tr, _ = s.sample()
    batch = s.tensors(tr)
    expected = s.normalizer(tr.obs, tr.goal)
    assert np.array_equal(batch.inputs.numpy(), expected)
    assert np.array_equal(batch.next_inputs.numpy(), s.normalizer(tr.next_obs, tr.goal))
    assert np.array_equal(batch.reward.numpy(), tr.reward) and batch.is_demo is None


def test_short_episodes_update_the_normaliser_with_their_steps_and_mark_terminal_rows():
    s = sampler(HerConfig(replay_strategy="none"), rows=256)
    episodes = {**tagged_episodes(4, SPEC.horizon), "lengths": np.array([3, 10, 1, 6])}
    episodes["terminated"] = np.array([True, False, True, False])
    s.store(episodes)
    assert s.normalizer.goal.count == 3 + 10 + 1 + 6  # steps stored, not 4 x T
    batch = s.next_batch()
    tr_terminal = batch.terminal
    assert tr_terminal is not None and set(tr_terminal.tolist()) == {0.0, 1.0}
    fetch = sampler(rows=64)
    fetch.store(tagged_episodes(4, SPEC.horizon))
    assert fetch.next_batch().terminal is None  # nothing terminal: the target is Baselines' exactly
