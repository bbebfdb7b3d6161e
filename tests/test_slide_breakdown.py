"""scripts/slide_breakdown.py: where the puck ended in a FetchSlide episode, from its track, the
per-target-distance table built from them, and the JSON file the breakdown scripts share."""

import json
import math

import numpy as np

from herkit.lab import episode_tracks
from herkit.lab import slide_breakdown as bd

START = np.array([1.3, 0.7, 0.42])


def track(*offsets: tuple[float, float, float]) -> np.ndarray:
    return np.array([START, *(START + np.array(o) for o in offsets)])


def test_the_miss_is_measured_along_and_across_the_line_to_the_target():
    # target 30 cm ahead and 40 cm to the left (50 cm away); the puck stops 20 cm along that line
    goal = START + [0.3, 0.4, 0.0]
    e = bd.episode_of(track((0.06, 0.08, 0.0), (0.12, 0.16, 0.0)), goal, success=False)
    assert math.isclose(e.distance, 0.5)
    assert math.isclose(e.moved, 0.2)
    assert math.isclose(e.along, -0.3)  # 30 cm short
    assert math.isclose(e.across, 0.0, abs_tol=1e-12)
    assert e.outcome == "short"
    # the same target, the puck 10 cm beyond it and 5 cm to the side: long; 20 cm to the side: wide
    unit, side = np.array([0.6, 0.8, 0.0]), np.array([-0.8, 0.6, 0.0])
    assert bd.episode_of(track(tuple(goal - START + 0.1 * unit + 0.05 * side)), goal, False).outcome == "long"
    wide = bd.episode_of(track(tuple(goal - START + 0.1 * unit - 0.2 * side)), goal, False)
    assert math.isclose(wide.along, 0.1) and math.isclose(wide.across, 0.2)
    assert wide.outcome == "wide"


def test_untouched_fell_off_and_success():
    goal = START + [0.5, 0.0, 0.0]
    assert bd.episode_of(track((0.005, 0, 0)), goal, False).outcome == "untouched"
    # struck 60 cm, then off the table's edge: fell off, not long
    fell = bd.episode_of(track((0.6, 0, 0), (0.7, 0, -0.3)), goal, False)
    assert math.isclose(fell.drop, 0.3) and fell.outcome == "fell off"
    # the largest move counts, not the last: knocked away and back to within 1 cm is still touched
    assert bd.episode_of(track((0.2, 0, 0), (0.005, 0, 0)), goal, False).outcome == "short"
    assert bd.episode_of(track((0.005, 0, 0)), goal, True).outcome == "success"


def test_the_table_is_split_by_target_distance_and_shares_are_within_each_bin():
    near = [bd.Episode(0.1, 0.1, 0.0, 0.0, 0.0, True)] * 3 + [bd.Episode(0.19, 0.0, -0.19, 0.0, 0.0, False)]
    far = [bd.Episode(0.7, 0.5, -0.2, 0.0, 0.0, False), bd.Episode(0.9, 0.9, 0.1, 0.0, 0.0, False)]
    mid = [bd.Episode(0.4, 0.4, 0.0, 0.1, 0.0, False)]  # exactly 40 cm: in 40-60
    table = bd.breakdown(near + far + mid)
    assert list(table) == ["0-20 cm", "20-40 cm", "40-60 cm", "60 cm or more"]
    assert table["0-20 cm"]["episodes"] == 4
    assert table["0-20 cm"]["success"] == 0.75 and table["0-20 cm"]["untouched"] == 0.25
    assert table["40-60 cm"] == {
        "episodes": 1,
        "success": 0.0,
        "untouched": 0.0,
        "fell off": 0.0,
        "short": 0.0,
        "long": 0.0,
        "wide": 1.0,
    }
    assert table["60 cm or more"]["short"] == 0.5 and table["60 cm or more"]["long"] == 0.5
    assert table["20-40 cm"]["episodes"] == 0 and math.isnan(table["20-40 cm"]["success"])


def test_save_json_keeps_other_sources_only_under_the_same_settings(tmp_path):
    path = tmp_path / "b.json"
    episode_tracks.save_json(path, {"seed": 1, "episodes": 10}, {"a": 1})
    episode_tracks.save_json(path, {"seed": 1, "episodes": 10}, {"b": 2, "a": 3})
    assert json.loads(path.read_text()) == {"seed": 1, "episodes": 10, "sources": {"a": 3, "b": 2}}
    episode_tracks.save_json(path, {"seed": 2, "episodes": 10}, {"c": 4})
    assert json.loads(path.read_text()) == {"seed": 2, "episodes": 10, "sources": {"c": 4}}
