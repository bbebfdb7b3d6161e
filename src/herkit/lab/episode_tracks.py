"""What the breakdown scripts (pnp_breakdown.py, slide_breakdown.py) share: the object's track in each
deterministic episode of an exported policy or of a demo set, and their JSON file.

A track is the achieved goal (the object's position) at every step, the first row the start; each
episode comes as ``(track, goal, success)``.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable, Iterator
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

Tracked = tuple[np.ndarray, np.ndarray, bool]


def policy_tracks(policy_path: Path, episodes: int, seed: int) -> Iterator[Tracked]:
    """Deterministic episodes of a policy (``herkit export`` file or run dir), reset seeds seed + i."""
    from herkit.core.envs import make_env
    from herkit.runtime.policies import load_policy

    policy = load_policy(policy_path)
    env = make_env(policy.env_id, policy.spec.env_kwargs)
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=seed + i)
            track, goal, success = [obs["achieved_goal"].copy()], obs["desired_goal"].copy(), False
            for _ in range(policy.spec.horizon):
                obs, _, terminated, truncated, info = env.step(policy(obs))
                track.append(obs["achieved_goal"].copy())
                success = bool(info["is_success"])
                if terminated or truncated:
                    break
            yield np.array(track), goal, success
    finally:
        env.close()


def demo_tracks(source: str) -> Iterator[Tracked]:
    """The episodes of a demo set (a Minari dataset, as ``herkit train --demos`` takes it)."""
    from herkit.data.demos import load_minari

    demos = load_minari(source)
    ag, goals = demos.episodes["achieved_goal"], demos.episodes["desired_goal"]
    for i, n in enumerate(demos.lengths):
        yield ag[i, : n + 1], goals[i, 0], bool(demos.success[i])


def save_json(path: Path, meta: dict, results: dict) -> None:
    """Write ``{**meta, "sources": results}``; a file with the same meta keeps its other sources."""
    if path.exists():
        saved = json.loads(path.read_text())
        if {k: saved.get(k) for k in meta} == meta:
            results = {**saved.get("sources", {}), **results}
    path.write_text(json.dumps({**meta, "sources": dict(sorted(results.items()))}, indent=1))


def policy_report(
    policy_path: Path,
    episodes: int,
    seed: int,
    summarise: Callable[..., Any],
    breakdown: Callable[[list[Any]], dict[str, dict[str, Any]]],
    bin_name: str,
    outcomes: tuple[str, ...],
) -> dict[str, Any]:
    """Run a policy's episodes, each through ``summarise(track, goal, success)`` (a dataclass with a
    ``success`` field), print ``breakdown``'s table of the ``outcomes`` shares per bin; its JSON entry."""
    run = [summarise(*t) for t in policy_tracks(policy_path, episodes, seed)]
    table = breakdown(run)
    rate = sum(e.success for e in run) / len(run)
    print(f"\n{policy_path}: success {rate:.3f} over {len(run)} episodes")
    print(f"| {bin_name} | episodes | success | failed: " + " | ".join(outcomes[1:]) + " |")
    print("|---" * (len(outcomes) + 2) + "|")
    for label, e in table.items():
        print(f"| {label} | {e['episodes']} | " + " | ".join(f"{e[k]:.2f}" for k in outcomes) + " |")
    return {"success_rate": rate, "bins": table, "episodes": [asdict(e) for e in run]}


def breakdown_main(
    description: str,
    demos_help: str,
    demo_report: Callable[[str], dict[str, Any]],
    summarise: Callable[..., Any],
    breakdown: Callable[[list[Any]], dict[str, dict[str, Any]]],
    bin_name: str,
    outcomes: tuple[str, ...],
) -> int:
    """The breakdown scripts' command line: each policy source through :func:`policy_report` (with
    ``summarise``, ``breakdown``, ``bin_name`` and ``outcomes``), or with ``--demos`` each source
    through ``demo_report(source)`` (each prints its table and returns its JSON entry), then the
    entries into ``--json``."""
    parser = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "sources", nargs="+", help="policy.pt files (herkit export) or run dirs; with --demos, demo sets"
    )
    parser.add_argument("--demos", action="store_true", help=demos_help)
    parser.add_argument("--episodes", type=int, default=200, help="episodes per policy")
    parser.add_argument("--seed", type=int, default=7_000_000, help="first episode's reset seed")
    parser.add_argument(
        "--json",
        type=Path,
        default=None,
        help="where to write the tables and every episode (added to the file if it has the same settings)",
    )
    args = parser.parse_args()
    results = {
        source: demo_report(source)
        if args.demos
        else policy_report(Path(source), args.episodes, args.seed, summarise, breakdown, bin_name, outcomes)
        for source in args.sources
    }
    if args.json:
        meta = {"demos": args.demos} if args.demos else {"seed": args.seed, "episodes": args.episodes}
        save_json(args.json, meta, results)
    return 0
