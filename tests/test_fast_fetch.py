import numpy as np
import pytest

from herkit.core.envs import FETCH_IDS, make_env
from herkit.core.fast_fetch import FastFetchObservations


@pytest.mark.parametrize("env_id", FETCH_IDS)
def test_fast_observations_equal_the_envs_own_at_every_step(env_id):
    plain, fast = make_env(env_id), make_env(env_id, fast_obs=True)
    assert isinstance(fast, FastFetchObservations) and fast.active
    rng = np.random.default_rng(0)
    for episode in range(2):
        a, _ = plain.reset(seed=episode)
        b, _ = fast.reset(seed=episode)
        for _ in range(50):
            for key in a:
                assert np.array_equal(a[key], b[key]), key  # bitwise, not approximately
            action = rng.uniform(-1, 1, 4)
            a, ra, ta, tra, ia = plain.step(action)
            b, rb, tb, trb, ib = fast.step(action)
            assert (ra, ta, tra, ia) == (rb, tb, trb, ib)
    assert np.array_equal(
        plain.unwrapped.compute_reward(a["achieved_goal"], b["desired_goal"], None),
        fast.unwrapped.compute_reward(b["achieved_goal"], b["desired_goal"], None),
    )
