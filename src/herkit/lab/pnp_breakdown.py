"""Where a FetchPickAndPlace policy fails: success by the target's height above the table, and what
the object did in each failed episode. Deterministic episodes through ``herkit.load_policy``, one
env, seeds ``--seed + i`` (apart from training's and from evaluate_results.py's). Prints a table per
policy and writes JSON.

    .venv/bin/python scripts/pnp_breakdown.py docs/results/paper/FetchPickAndPlace-v4/*/s1/policy.pt \\
        --episodes 200 --json docs/results/paper/breakdown.json
    .venv/bin/python scripts/pnp_breakdown.py --demos runs/sweeps/paper/FetchPickAndPlace-v4/TD3-HER/s1/demos

With ``--demos`` it reads demo sets instead (Minari datasets, as ``herkit train --demos`` takes them):
how many of their episodes have each kind of target, and in how many the object was lifted.

Half of PickAndPlace's targets are on the table (the object only has to be pushed there) and half in
the air, up to 45 cm above it (it has to be grasped and lifted): a policy that pushes well and never
lifts succeeds on about half of the episodes. Each failure is one of: ``untouched`` (the object moved
less than 1 cm), ``not lifted`` (moved, never 2 cm above its start), ``lifted, missed`` (raised but
not within the 5 cm success radius at the end).
"""

from __future__ import annotations

import math
import sys
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from herkit.lab.episode_tracks import breakdown_main, demo_tracks

# Target heights above the object's resting height, in metres: on the table, low, middle, high.
HEIGHT_BINS = (0.0, 0.01, 0.10, 0.25, 0.46)
MOVED = 0.01  # the object counts as touched once it is this far from where it started
LIFTED = 0.02  # ... and as lifted once it is this far above its start
OUTCOMES = ("success", "untouched", "not lifted", "lifted, missed")


@dataclass(frozen=True)
class Episode:
    goal_height: float  # target z above the object's starting z
    moved: float  # largest distance of the object from its start
    lifted: float  # largest rise of the object above its start
    success: bool

    @property
    def outcome(self) -> str:
        if self.success:
            return "success"
        if self.moved < MOVED:
            return "untouched"
        if self.lifted < LIFTED:
            return "not lifted"
        return "lifted, missed"


def episode_of(object_track: np.ndarray, goal: np.ndarray, success: bool) -> Episode:
    """Summarise one episode from the object's positions (T+1, 3), the first the start, and its goal."""
    start = object_track[0]
    return Episode(
        goal_height=float(goal[2] - start[2]),
        moved=float(np.linalg.norm(object_track - start, axis=1).max()),
        lifted=float((object_track[:, 2] - start[2]).max()),
        success=bool(success),
    )


def bin_label(low: float, high: float) -> str:
    return "on the table" if low == 0.0 else f"{100 * low:.0f}-{100 * high:.0f} cm up"


def binned(episodes: list[Episode]) -> dict[str, list[Episode]]:
    """The episodes by target height (HEIGHT_BINS; a target a hair below the start is on the table)."""
    bins: dict[str, list[Episode]] = {}
    for low, high in zip(HEIGHT_BINS[:-1], HEIGHT_BINS[1:]):
        bins[bin_label(low, high)] = [
            e for e in episodes if low <= e.goal_height < high or (low == 0.0 > e.goal_height)
        ]
    return bins


def breakdown(episodes: list[Episode]) -> dict[str, dict[str, float | int]]:
    """Per target-height bin: episodes, success rate, and the share of each failure outcome."""
    table: dict[str, dict[str, float | int]] = {}
    for label, rows in binned(episodes).items():
        n = len(rows)
        entry: dict[str, float | int] = {"episodes": n}
        for outcome in OUTCOMES:
            entry[outcome] = sum(e.outcome == outcome for e in rows) / n if n else float("nan")
        table[label] = entry
    return table


def demo_episodes(source: str) -> list[Episode]:
    """The episodes of a demo set, summarised as :func:`episode_of` does (each one a success)."""
    return [episode_of(*t) for t in demo_tracks(source)]


def demo_table(episodes: list[Episode]) -> dict[str, dict[str, float | int]]:
    """Per target-height bin: demo episodes, and the share of them in which the object was lifted."""
    return {
        label: {
            "episodes": len(rows),
            "lifted": sum(e.lifted >= LIFTED for e in rows) / len(rows) if rows else math.nan,
        }
        for label, rows in binned(episodes).items()
    }


def demo_report(source: str) -> dict[str, Any]:
    """Print a demo set's table; its JSON entry."""
    episodes = demo_episodes(source)
    table = demo_table(episodes)
    print(f"\n{source}: {len(episodes)} demo episodes")
    print("| target | episodes | share | object lifted 2 cm or more |")
    print("|---|---|---|---|")
    for label, e in table.items():
        print(f"| {label} | {e['episodes']} | {e['episodes'] / len(episodes):.2f} | {e['lifted']:.2f} |")
    return {"bins": table, "episodes": [asdict(e) for e in episodes]}


def main() -> int:
    demos_help = "the sources are demo sets: what their episodes show"
    return breakdown_main(__doc__, demos_help, demo_report, episode_of, breakdown, "target", OUTCOMES)


if __name__ == "__main__":
    sys.exit(main())
