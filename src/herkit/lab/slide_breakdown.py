"""Where a FetchSlide policy fails: success by how far the target is from the puck's start, and where
the puck ended in each failed episode. Deterministic episodes through ``herkit.load_policy``, one env,
seeds ``--seed + i`` (apart from training's and from evaluate_results.py's). Prints a table per policy
and writes JSON; pnp_breakdown.py does the same for FetchPickAndPlace.

    .venv/bin/python scripts/slide_breakdown.py docs/results/paper/FetchSlide-v4/*/s1/policy.pt \\
        --episodes 200 --json docs/results/paper/slide-breakdown.json
    .venv/bin/python scripts/slide_breakdown.py --demos runs/sweeps/paper/FetchSlide-v4/TD3-HER/s1/demos

With ``--demos`` it reads demo sets instead: how many of their episodes have each target distance.

FetchSlide's target is 0-80 cm ahead of the puck on a slippery table, most of it beyond the arm's
reach: the puck has to be struck, not pushed, and the strike's strength sets how far it goes. Each
failure is one of: ``untouched`` (the puck moved less than 1 cm), ``fell off`` (it ended 5 cm or more
below its start: off the table), ``short`` / ``long`` (it stopped before / beyond the target, along
the line from its start to the target, by more than it is off to the side), ``wide`` (off to the side
more than along).
"""

from __future__ import annotations

import math
import sys
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from herkit.lab.episode_tracks import breakdown_main, demo_tracks

# Target distances from the puck's start, in metres (the env draws 0 to about 0.85).
DISTANCE_BINS = (0.0, 0.2, 0.4, 0.6, 1.0)
MOVED = 0.01  # the puck counts as touched once it is this far from where it started
FELL = 0.05  # ... and as off the table once it ends this far below its start
OUTCOMES = ("success", "untouched", "fell off", "short", "long", "wide")


@dataclass(frozen=True)
class Episode:
    distance: float  # target's distance from the puck's start, in the table's plane
    moved: float  # largest distance of the puck from its start
    along: float  # end position minus target, along start -> target (negative: short of it)
    across: float  # end position's distance from that line
    drop: float  # start height minus end height
    success: bool

    @property
    def outcome(self) -> str:
        if self.success:
            return "success"
        if self.moved < MOVED:
            return "untouched"
        if self.drop >= FELL:
            return "fell off"
        if abs(self.along) >= self.across:
            return "short" if self.along < 0 else "long"
        return "wide"


def episode_of(puck_track: np.ndarray, goal: np.ndarray, success: bool) -> Episode:
    """Summarise one episode from the puck's positions (T+1, 3), the first the start, and its goal."""
    start, end = puck_track[0], puck_track[-1]
    to_goal = goal[:2] - start[:2]
    distance = float(np.linalg.norm(to_goal))
    unit = to_goal / distance if distance > 0 else np.array([1.0, 0.0])
    miss = end[:2] - goal[:2]
    return Episode(
        distance=distance,
        moved=float(np.linalg.norm(puck_track - start, axis=1).max()),
        along=float(miss @ unit),
        across=float(abs(miss[0] * unit[1] - miss[1] * unit[0])),
        drop=float(start[2] - end[2]),
        success=bool(success),
    )


def binned(episodes: list[Episode]) -> dict[str, list[Episode]]:
    """The episodes by target distance (DISTANCE_BINS, the last open-ended)."""
    edges = list(zip(DISTANCE_BINS[:-1], DISTANCE_BINS[1:]))
    bins: dict[str, list[Episode]] = {}
    for i, (low, high) in enumerate(edges):
        last = i == len(edges) - 1
        label = f"{100 * low:.0f} cm or more" if last else f"{100 * low:.0f}-{100 * high:.0f} cm"
        bins[label] = [e for e in episodes if low <= e.distance and (last or e.distance < high)]
    return bins


def breakdown(episodes: list[Episode]) -> dict[str, dict[str, float | int]]:
    """Per target-distance bin: episodes, success rate, and the share of each failure outcome."""
    table: dict[str, dict[str, float | int]] = {}
    for label, rows in binned(episodes).items():
        n = len(rows)
        entry: dict[str, float | int] = {"episodes": n}
        for outcome in OUTCOMES:
            entry[outcome] = sum(e.outcome == outcome for e in rows) / n if n else math.nan
        table[label] = entry
    return table


def demo_report(source: str) -> dict[str, Any]:
    """Print how many of a demo set's episodes have each target distance; its JSON entry."""
    episodes = [episode_of(*t) for t in demo_tracks(source)]
    counts = {label: len(rows) for label, rows in binned(episodes).items()}
    print(f"\n{source}: {len(episodes)} demo episodes")
    print("| target distance | episodes | share |")
    print("|---|---|---|")
    for label, n in counts.items():
        print(f"| {label} | {n} | {n / max(len(episodes), 1):.2f} |")
    return {"bins": counts, "episodes": [asdict(e) for e in episodes]}


def main() -> int:
    demos_help = "the sources are demo sets: their target distances"
    return breakdown_main(__doc__, demos_help, demo_report, episode_of, breakdown, "target distance", OUTCOMES)


if __name__ == "__main__":
    sys.exit(main())
