"""scripts/scripted_pnp_demos.py: the hand-written PickAndPlace controller really grasps and lifts,
so that a student of its demos sees what the trained teachers' demos lack."""

import numpy as np

from herkit.core.envs import make_env
from herkit.lab import scripted_pnp as scripted


def test_the_controller_solves_targets_on_the_table_and_in_the_air():
    env = make_env(scripted.ENV_ID)
    heights, lifts, successes = [], [], []
    try:
        for seed in range(8):
            obs, _ = env.reset(seed=seed)
            start = obs["achieved_goal"].copy()
            rise = 0.0
            for _ in range(50):
                obs, _, _, _, info = env.step(
                    scripted.scripted_actions(obs["observation"][None], obs["desired_goal"][None])[0]
                )
                rise = max(rise, obs["achieved_goal"][2] - start[2])
            heights.append(obs["desired_goal"][2] - start[2])
            lifts.append(rise)
            successes.append(info["is_success"])
    finally:
        env.close()
    heights, lifts = np.array(heights), np.array(lifts)
    assert all(successes)
    high = heights > 0.1
    assert high.any() and (~high).any()  # these seeds give both kinds of target
    assert (lifts[high] > heights[high] - 0.05).all()  # in the air it lifted the object to the target


def test_actions_are_bounded_and_the_fingers_close_only_around_the_object():
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(64, 25))
    obs[:, 6:9] *= 0.01  # the object within a few cm of the gripper: some inside AROUND, some not
    a = scripted.scripted_actions(obs, rng.normal(size=(64, 3)))
    assert a.shape == (64, 4) and a.dtype == np.float32
    assert np.abs(a).max() <= 1.0
    around = np.linalg.norm(obs[:, 6:9], axis=1) < scripted.AROUND
    assert around.any() and (~around).any()
    np.testing.assert_array_equal(a[:, 3], np.where(around, -1.0, 1.0))
