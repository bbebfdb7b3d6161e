"""scripts/pnp_breakdown.py: the outcome of a PickAndPlace episode from the object's track, and the
per-target-height table built from them."""

import math

import numpy as np

from herkit.lab import pnp_breakdown as bd

START = np.array([1.3, 0.7, 0.425])


def track(*offsets: tuple[float, float, float]) -> np.ndarray:
    return np.array([START, *(START + np.array(o) for o in offsets)])


def test_an_episode_keeps_the_largest_move_and_rise_not_the_last():
    # lifted 5 cm, then dropped back to the table 3 cm away: still "lifted, missed"
    e = bd.episode_of(track((0, 0, 0.05), (0.03, 0, 0.0)), START + [0, 0, 0.2], success=False)
    assert math.isclose(e.goal_height, 0.2)
    assert math.isclose(e.lifted, 0.05)
    assert math.isclose(e.moved, 0.05)
    assert e.outcome == "lifted, missed"


def test_outcomes_untouched_not_lifted_and_success():
    goal = START + [0, 0, 0.3]
    assert bd.episode_of(track((0.005, 0, 0)), goal, False).outcome == "untouched"
    assert bd.episode_of(track((0.1, 0, 0.01)), goal, False).outcome == "not lifted"
    # success wins whatever the object did
    assert bd.episode_of(track((0.005, 0, 0)), goal, True).outcome == "success"


def test_the_table_is_split_by_target_height_and_shares_are_within_each_bin():
    on_table = [bd.Episode(0.0, 0.1, 0.0, True)] * 3 + [bd.Episode(-0.001, 0.1, 0.0, False)]
    high = [bd.Episode(0.3, 0.0, 0.0, False)] * 2
    low = [bd.Episode(0.05, 0.1, 0.03, False)]
    table = bd.breakdown(on_table + high + low)
    assert list(table) == ["on the table", "1-10 cm up", "10-25 cm up", "25-46 cm up"]
    assert table["on the table"]["episodes"] == 4  # a target a hair below the start is on the table
    assert table["on the table"]["success"] == 0.75
    assert table["on the table"]["not lifted"] == 0.25
    assert table["1-10 cm up"] == {
        "episodes": 1,
        "success": 0.0,
        "untouched": 0.0,
        "not lifted": 0.0,
        "lifted, missed": 1.0,
    }
    assert table["25-46 cm up"]["untouched"] == 1.0
    assert table["10-25 cm up"]["episodes"] == 0 and math.isnan(table["10-25 cm up"]["success"])


def test_a_demo_table_counts_episodes_and_lifts_per_bin():
    demos = [bd.Episode(0.0, 0.1, 0.0, True), bd.Episode(0.0, 0.1, 0.03, True), bd.Episode(0.3, 0.3, 0.3, True)]
    table = bd.demo_table(demos)
    assert table["on the table"] == {"episodes": 2, "lifted": 0.5}
    assert table["25-46 cm up"] == {"episodes": 1, "lifted": 1.0}
    assert table["1-10 cm up"]["episodes"] == 0 and math.isnan(table["1-10 cm up"]["lifted"])
