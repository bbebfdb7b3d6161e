"""Time to solve: how long until a policy works, per variant and seed, measured side by side.

Runs the runs of a sweep spec one at a time (skipping finished ones, resuming interrupted ones), and
before and after each run times one SB3 TD3+HER paper epoch on FetchPush as the machine's clock (this
machine's speed drifts 2-3x by the hour, and by up to 1.5x within a 10-minute run: the mean of the two
is the run's clock; runs timed only before it, as the first ones were, use that one). Then, per
variant: the epoch and the wall time at which test success first reached 0.5 and 0.9, in seconds and
in SB3 epochs; the median and spread over seeds; how many seeds never got there; the paired per-seed
differences against the baseline; and the protocol's verdict on whether the variant may become the
default. Writes JSON and a figure (success against wall time and against env steps, with the
published env steps to 0.9 marked where known).

    python benchmarks/time_to_solve.py experiments/time-to-solve-push.toml --baseline fp32 \\
        -o docs/benchmarks/time-to-solve-push
    python benchmarks/time_to_solve.py SPEC --baseline fp32 --no-train      # analyse what is there
    python benchmarks/time_to_solve.py SPEC --baseline fp32 --extra fp32/s1=docs/results/x-progress.csv
    python benchmarks/time_to_solve.py SPEC --baseline fp32 --variants tqc-bf16h --seeds 3 4

The protocol (for a change of numerics or data), over the paired seeds, those that both the variant
and the baseline finished (at least 5: the specs' seeds 1-5), each run cut at its first epoch with test
success >= 0.9 (where the protocol's runs stop; a run made elsewhere may go on): the variant's median
epoch to 0.9 is at most 1 epoch later than the baseline's (a seed that never got there ranks after
every seed that did, one epoch after the latest of them and after the budget); no more of its paired
seeds fail to reach 0.9; and its mean test success, over the epochs both runs of a pair have, is lower
than its pair's in at most 3 pairs. Runs still going or cut short are shown but neither paired nor
counted as failing.

A variant that changes what an epoch costs as well as what it learns from (fewer updates a cycle, a
smaller batch) is judged in SB3 epochs instead, where the spec's ``[protocol]`` table names it
(``in_sb3_epochs = [...]``): over the paired seeds both of whose runs finished and have a clock (at
least 5), its median SB3 epochs to 0.9 is no more than the baseline's (a seed that never got there
ranks after every seed that did, so a median that falls on such a seed is later than any solve, and
two such medians tie); no more of its paired seeds fail; and its mean test success over the SB3 epochs
both runs of a pair have (each test weighted by its epoch's length in SB3 epochs, each run cut at its
first 0.9) is lower than its pair's in at most 3 pairs. Such a variant trades epochs for cheaper ones,
so the epoch checks would judge the trade, not the result: they are not applied to it.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from herkit.lab import sweep
from herkit.runtime.logger import read_progress
from herkit.runtime.rundir import RunDir

THRESHOLDS = (0.5, 0.9)
# The table's median row: each cell's key, the level whose epoch says if a seed got there, and the
# entry without which a run has no such measure (no env_steps column, no clock): such runs are left out.
MEDIAN_CELLS = {
    "epoch_0.5": (0.5, None),
    "env_steps_0.9": (0.9, "env_steps_per_epoch"),
    "wall_0.9_s": (0.9, None),
    "sb3_epochs_0.9": (0.9, "sb3_epoch_s"),
}


def median_seeds(summary: dict[str, Any], key: str) -> list[dict[str, Any]]:
    """The seeds a median row's cell counts: those with the measure that got there or finished."""
    level, needs = MEDIAN_CELLS[key]
    seeds = summary["seeds"].values()
    return [e for e in seeds if (needs is None or e[needs]) and (e["finished"] or e[f"epoch_{level}"] is not None)]


def first_row_reaching(rows: list[dict[str, float]], level: float) -> dict[str, float] | None:
    """The progress row of the first epoch whose test success is >= level."""
    return next((row for row in rows if row["test/success_rate"] >= level), None)


def median_or_never(values: list[float | None]) -> float | None:
    """The median, a seed that never got there (None) counting as later than any that did; None where
    the median falls on such a seed."""
    ranked = sorted(values, key=lambda v: math.inf if v is None else v)
    half = len(ranked) // 2
    if len(ranked) % 2:
        return ranked[half]
    low, high = (ranked[half - 1], ranked[half]) if ranked else (None, None)
    return None if low is None or high is None else (low + high) / 2


def to_solve(curve: list[float], level: float = THRESHOLDS[-1]) -> list[float]:
    """The curve up to and with its first epoch >= level: where the protocol's runs stop."""
    hit = next((i for i, x in enumerate(curve) if x >= level), None)
    return curve if hit is None else curve[: hit + 1]


def mean_over_time(curve: list[float], times: list[float], until: float) -> float:
    """Mean test success over [0, ``until``], each test's success standing for its own epoch (the span
    since the previous test; the first from 0): the epoch mean where epochs are equally long."""
    if until <= 0:  # no time at all (a run's wall clock starts before its first test): its first test
        return curve[0] if curve else 0.0
    total, start = 0.0, 0.0
    for success, end in zip(curve, times):
        total += success * max(0.0, min(end, until) - start)
        start = end
        if end >= until:
            break
    return total / until


# Where a run's time to 0.9 went: progress.csv's per-epoch timers (herkit's Trainer), and the rest of
# the wall time (policy calls, HER sampling, tests, checkpoints, logging). With overlapped rollouts
# the envs step beside the updates, and time/env_s holds only what the loop spent on them itself.
PHASES = ("env stepping", "updates", "the rest")
PHASE_COLUMNS = ("time/env_s", "time/learner_s")


def phases(rows: list[dict[str, float]], clock: float | None) -> dict[str, float] | None:
    """The SB3 epochs that ``rows`` (a run up to and with its first epoch at 0.9) spent stepping the envs
    (time/env_s), in the updates (time/learner_s) and in the rest of the wall time; None where there are
    no rows (it never got there) or no clock, or progress.csv lacks the timers (a run made elsewhere)."""
    if not rows or not clock or any(math.isnan(row.get(k, math.nan)) for row in rows for k in PHASE_COLUMNS):
        return None
    env, learner = (sum(row[k] for row in rows) for k in PHASE_COLUMNS)
    return dict(zip(PHASES, (env / clock, learner / clock, (rows[-1]["wall_s"] - env - learner) / clock)))


def differences(mine: dict[str, Any], theirs: dict[str, Any]) -> dict[str, float | None]:
    """A pair's per-seed differences (variant minus baseline), None where either run lacks the measure."""
    keys = ("epoch_0.5", "epoch_0.9", "wall_0.9_s", "sb3_epochs_0.9")
    return {k: mine[k] - theirs[k] if mine[k] is not None and theirs[k] is not None else None for k in keys}


def ranked_medians(groups: list[list[int | None]], budget: int) -> tuple[list[float | None], int]:
    """Median epoch to solve of each group of seeds, compared with each other: a seed that never solved
    (None) ranks after every seed of the groups that did and after the budget (a run made elsewhere may
    have gone on longer). Returns the medians and the rank given to a failure."""
    never = max([budget, *(e for group in groups for e in group if e is not None)]) + 1
    medians = [statistics.median([never if e is None else e for e in group]) if group else None for group in groups]
    return medians, never


def env_steps_per_epoch(rows: list[dict[str, float]]) -> float | None:
    """Env steps in the first epoch (all workers'), None where progress.csv lacks the column."""
    return float(rows[0]["env_steps"]) if rows and "env_steps" in rows[0] else None


def clock_seconds(clock: float | dict[str, float] | None) -> float | None:
    """The machine's SB3 epoch over a run: the mean of the timings before and after it where both
    exist (the machine's speed drifts within a run), else the one timed before it."""
    if clock is None or isinstance(clock, (int, float)):
        return clock
    timed = [clock[k] for k in ("before", "after") if clock.get(k) is not None]
    return statistics.fmean(timed) if timed else None


Clock = Callable[[str, int], float]  # (env id, seed) -> seconds of one SB3 paper epoch on this machine


def merge_clocks(committed: dict[str, Any], new: dict[str, Any], keys: list[str]) -> dict[str, Any]:
    """The committed clocks with the ``keys`` of a later benchmark call's clocks file. A run that
    resumed from a checkpoint in a call whose file had no timing of it (``started_earlier``: another
    ``-o``, or a session that collected its first part as unfinished) keeps the committed "before" of
    its first part; the later call's timings go under "resumed", its "after" stays the run's after."""
    merged = dict(committed)
    for key in keys:
        entry, first = new[key], committed.get(key)
        if entry.get("started_earlier") and isinstance(first, dict) and "before" in first:
            later = [*first.get("resumed", []), entry["before"], *entry.get("resumed", [])]
            entry = {
                "before": first["before"],
                "resumed": later,
                **({"after": entry["after"]} if "after" in entry else {}),
            }
        merged[key] = entry
    return merged


def run_sweep(
    spec_path: Path,
    clocks: dict[str, Any],
    clock_env: str,
    save: Any,
    later: set[tuple[str, int]],
    variants: set[str] | None = None,
    seeds: set[int] | None = None,
    clock: Clock | None = None,
) -> None:
    """Every unfinished run of the spec (of ``variants`` and ``seeds`` if given), one at a time, each
    between two SB3 epoch timings (before, and after it if it finished); the runs in ``later``
    (variant, seed) last: finished runs from elsewhere (--extra) already stand in for them. A run that
    resumes from its checkpoint keeps its first "before" timing and adds the new one under "resumed"
    (listed, not used: the clock is the mean of before and after); one that resumes with no timing in
    ``clocks`` is marked ``started_earlier`` (merge_clocks puts its first timing back); a run with no
    checkpoint starts again and is timed again."""
    assert clock is not None, "run_sweep needs the clock that times an SB3 epoch (benchmarks/time_to_solve.py's)"
    spec = sweep.load(spec_path, log=lambda line: print(line, flush=True))
    unknown = (variants or set()) - {r.variant for r in spec.runs}
    if unknown:
        raise SystemExit(f"time_to_solve: no variant {', '.join(sorted(unknown))} in {spec_path}")
    for run in sorted(spec.runs, key=lambda r: (r.variant, r.seed) in later):
        if run.finished() or (variants and run.variant not in variants) or (seeds and run.seed not in seeds):
            continue
        timed, now = clocks.get(run.name), clock(clock_env, run.seed)
        resumes = RunDir(run.out).has_checkpoint()
        if resumes and timed and "before" in timed:
            timed.setdefault("resumed", []).append(now)  # the run goes on: its first timing stays its clock
            what = "resumed after"
        elif resumes:  # resumed, but its first part was timed in another file
            clocks[run.name], what = {"before": now, "started_earlier": True}, "resumed after (first timed elsewhere)"
        else:
            clocks[run.name], what = {"before": now}, "before it"  # a new run, or one started again
        save()
        print(f"{run.name}: SB3 paper epoch {what} {now:.1f} s", flush=True)
        single = sweep.Sweep([run], spec.out, 1, spec.spec_path, spec.log)
        if sweep.run(single):
            print(f"{run.name}: {run.state} {run.message}", flush=True)
        if run.finished():
            clocks[run.name]["after"] = clock(clock_env, run.seed)
            save()
            print(f"{run.name}: SB3 paper epoch after it {clocks[run.name]['after']:.1f} s", flush=True)


def analyse(
    runs: dict[str, dict[int, list[dict[str, float]]]],
    clocks: dict[str, dict[int, Any]],
    baseline: str,
    budget: int,
    unfinished: frozenset[tuple[str, int]] = frozenset(),
    in_sb3_epochs: frozenset[str] = frozenset(),
) -> dict[str, Any]:
    """Per-variant summaries, paired differences and the protocol's verdict. ``clocks``: each run's SB3
    epoch (seconds, or {"before": s, "after": s}). Runs in ``unfinished`` (variant, seed) are still
    going or were cut short: shown, but not counted as failing to get there; so is a run with no epoch.
    Variants in ``in_sb3_epochs`` are judged in SB3 epochs, over the pairs with a clock (the module's
    docstring)."""
    out: dict[str, Any] = {"variants": {}, "baseline": baseline, "budget_epochs": budget}
    for variant, seeds in runs.items():
        per_seed = {}
        for seed, rows in sorted(seeds.items()):
            timed = clocks.get(variant, {}).get(seed)
            clock = clock_seconds(timed)
            entry: dict[str, Any] = {"epochs_run": len(rows), "sb3_epoch_s": clock}
            entry["sb3_epoch_timed_s"] = timed if isinstance(timed, dict) or timed is None else {"before": timed}
            entry["finished"] = bool(rows) and (variant, seed) not in unfinished
            entry["env_steps_per_epoch"] = env_steps_per_epoch(rows)
            entry["curve"] = [r["test/success_rate"] for r in rows]
            entry["mean_success"] = statistics.fmean(to_solve(entry["curve"])) if rows else None  # up to 0.9
            entry["wall"] = [r["wall_s"] for r in rows]
            entry["env_steps"] = [r["env_steps"] for r in rows] if entry["env_steps_per_epoch"] else None
            for level in THRESHOLDS:
                row = first_row_reaching(rows, level)
                entry[f"epoch_{level}"] = int(row["epoch"]) if row else None
                entry[f"wall_{level}_s"] = float(row["wall_s"]) if row else None
                entry[f"env_steps_{level}"] = float(row["env_steps"]) if row and "env_steps" in row else None
                entry[f"sb3_epochs_{level}"] = row["wall_s"] / clock if row and clock else None
            solved = rows[: len(to_solve(entry["curve"]))] if entry["epoch_0.9"] is not None else []
            entry["phases_sb3_epochs_0.9"] = phases(solved, clock)
            per_seed[seed] = entry
        summary: dict[str, Any] = {"seeds": per_seed}
        for level in THRESHOLDS:
            for key in (f"epoch_{level}", f"wall_{level}_s", f"env_steps_{level}", f"sb3_epochs_{level}"):
                values = [e[key] for e in per_seed.values() if e[key] is not None]
                summary[f"median_{key}"] = statistics.median(values) if values else None
                summary[f"range_{key}"] = [min(values), max(values)] if values else None
            summary[f"failed_{level}"] = sum(e[f"epoch_{level}"] is None and e["finished"] for e in per_seed.values())
        summary["unfinished"] = sorted(seed for seed, e in per_seed.items() if not e["finished"])
        split = [e["phases_sb3_epochs_0.9"] for e in per_seed.values() if e["phases_sb3_epochs_0.9"]]
        summary["median_phases_sb3_epochs_0.9"] = (
            {phase: statistics.median(p[phase] for p in split) for phase in PHASES} if split else None
        )
        # Over the variant's own seeds, for the table; the verdict compares the paired seeds' (below).
        counted = [e["epoch_0.9"] for e in per_seed.values() if e["finished"] or e["epoch_0.9"] is not None]
        (summary["median_epoch_0.9_with_failures"],), summary["never_ranked_as"] = ranked_medians([counted], budget)
        for key in MEDIAN_CELLS:  # the table's median row: a failure (None) ranked after every solve
            summary[f"median_{key}_with_failures"] = median_or_never([e[key] for e in median_seeds(summary, key)])
        out["variants"][variant] = summary
    base = out["variants"].get(baseline)
    for variant, summary in out["variants"].items():
        if base is None or variant == baseline:
            continue
        if variant in in_sb3_epochs:
            summary["paired"], summary["protocol"] = judge_in_sb3_epochs(summary, base)
            continue
        finished = {seed for seed, e in summary["seeds"].items() if e["finished"]}
        pairs = sorted(finished & {seed for seed, e in base["seeds"].items() if e["finished"]})
        diffs, lower = {}, 0
        for seed in pairs:
            a, b = summary["seeds"][seed], base["seeds"][seed]
            mine_curve, their_curve = to_solve(a["curve"]), to_solve(b["curve"])
            n = min(len(mine_curve), len(their_curve))
            lower += statistics.fmean(mine_curve[:n]) < statistics.fmean(their_curve[:n])
            diffs[seed] = differences(a, b)
        (mine, theirs), never = ranked_medians(
            [[v["seeds"][s]["epoch_0.9"] for s in pairs] for v in (summary, base)], budget
        )
        failed = [sum(v["seeds"][s]["epoch_0.9"] is None for s in pairs) for v in (summary, base)]
        checks = {  # no pairs yet: nothing to compare, so no check passes
            "median epoch to 0.9 at most 1 later": mine is not None and theirs is not None and mine - theirs <= 1,
            "no more seeds failing 0.9": bool(pairs) and failed[0] <= failed[1],
            "mean success lower in at most 3 pairs": bool(pairs) and lower <= 3,
            "5 paired seeds": len(pairs) >= 5,
        }
        summary["paired"] = {
            "seeds": pairs,
            "differences": diffs,
            "pairs_with_lower_mean": lower,
            "median_epoch_0.9": [mine, theirs],
            "failed_0.9": failed,
            "never_ranked_as": never,
        }
        summary["protocol"] = {"checks": checks, "may_become_default": all(checks.values())}
        sizes = {e["env_steps_per_epoch"] for e in (*summary["seeds"].values(), *base["seeds"].values())}
        if len(sizes - {None}) > 1:  # e.g. another worker count: an epoch is not the same unit of data
            summary["protocol"]["note"] = (
                "epochs of different sizes (env steps per epoch: "
                + ", ".join(f"{x:,.0f}" for x in sorted(sizes - {None}))
                + "): the epoch checks compare unlike units; compare env steps and SB3 epochs to 0.9"
            )
    return out


def judge_in_sb3_epochs(summary: dict[str, Any], base: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """The paired comparison and the verdict of a variant judged in SB3 epochs against ``base``: over
    the seeds whose runs both finished and have a clock (the module's docstring)."""

    def timed(e: dict[str, Any]) -> bool:
        return bool(e["finished"] and e["sb3_epoch_s"])

    pairs = sorted(
        s for s, e in summary["seeds"].items() if timed(e) and s in base["seeds"] and timed(base["seeds"][s])
    )
    diffs, lower = {}, 0
    for seed in pairs:
        a, b = summary["seeds"][seed], base["seeds"][seed]
        cut = [(to_solve(e["curve"]), [w / e["sb3_epoch_s"] for w in e["wall"]]) for e in (a, b)]
        until = min(times[len(curve) - 1] for curve, times in cut)
        own_mean, their_mean = (mean_over_time(curve, times, until) for curve, times in cut)
        lower += own_mean < their_mean
        diffs[seed] = differences(a, b)
    medians = [
        median_or_never([v["seeds"][s]["sb3_epochs_0.9"] for s in pairs]) if pairs else None for v in (summary, base)
    ]
    failed = [sum(v["seeds"][s]["epoch_0.9"] is None for s in pairs) for v in (summary, base)]
    mine, theirs = (math.inf if m is None else m for m in medians)  # a median on a failure: after every solve
    checks = {  # no pairs yet: nothing to compare, so no check passes
        "median SB3 epochs to 0.9 no more": bool(pairs) and mine <= theirs,
        "no more seeds failing 0.9": bool(pairs) and failed[0] <= failed[1],
        "mean success (over SB3 epochs) lower in at most 3 pairs": bool(pairs) and lower <= 3,
        "5 paired seeds with clocks": len(pairs) >= 5,
    }
    paired = {
        "unit": "sb3_epochs",
        "seeds": pairs,
        "differences": diffs,
        "pairs_with_lower_mean": lower,
        "median_sb3_epochs_0.9": medians,
        "failed_0.9": failed,
    }
    return paired, {"unit": "sb3_epochs", "checks": checks, "may_become_default": all(checks.values())}


def median_cell(summary: dict[str, Any], key: str, show: Callable[[Any], str]) -> str:
    """A median row's cell: "never" where a seed that never got there is the median."""
    value = summary[f"median_{key}_with_failures"]
    return "never" if value is None and any(e[key] is None for e in median_seeds(summary, key)) else show(value)


def table(result: dict[str, Any]) -> str:
    lines = [
        "| variant | seed | epoch 0.5 | epoch 0.9 | env steps to 0.9 | wall 0.9 (min) | SB3 epochs to 0.9 "
        "| SB3 epoch (s): mean (before / after) | mean success (to 0.9) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]

    def fmt(x: Any, spec: str = "") -> str:
        return "-" if x is None else format(x, spec)

    def steps(x: Any) -> str:
        return "-" if x is None else f"{x / 1000:.0f}k"

    for variant, summary in result["variants"].items():
        for seed, e in summary["seeds"].items():
            wall = e["wall_0.9_s"] / 60 if e["wall_0.9_s"] is not None else None
            running = "" if e.get("finished", True) else f" (unfinished, {e['epochs_run']} epochs)"
            timed = e.get("sb3_epoch_timed_s") or {}
            clock = fmt(e["sb3_epoch_s"], ".1f")
            if "after" in timed:
                clock += f" ({timed['before']:.1f} / {timed['after']:.1f})"
            lines.append(
                f"| {variant} | {seed}{running} | {fmt(e['epoch_0.5'])} | {fmt(e['epoch_0.9'])} | "
                f"{steps(e.get('env_steps_0.9'))} | {fmt(wall, '.1f')} | "
                f"{fmt(e['sb3_epochs_0.9'], '.1f')} | {clock} | "
                f"{fmt(e['mean_success'], '.3f')} |"
            )
        failed = summary["failed_0.9"]
        counted = f"{failed} failed, as epoch {summary['never_ranked_as']}" if failed else "0 failed"
        lines.append(
            f"| **{variant}** | median | {median_cell(summary, 'epoch_0.5', fmt)} | "
            f"{fmt(summary['median_epoch_0.9_with_failures'])} ({counted}) | "
            f"{median_cell(summary, 'env_steps_0.9', steps)} | "
            f"{median_cell(summary, 'wall_0.9_s', lambda x: fmt(x / 60 if x is not None else None, '.1f'))} | "
            f"{median_cell(summary, 'sb3_epochs_0.9', lambda x: fmt(x, '.1f'))} | | |"
        )
    split = {v: m["median_phases_sb3_epochs_0.9"] for v, m in result["variants"].items()}
    if any(split.values()):
        lines.append("\nWhere the SB3 epochs to 0.9 went (medians over the seeds that got there with a clock):")
        for variant, median in split.items():
            if median:
                lines.append(f"- {variant}: " + ", ".join(f"{phase} {median[phase]:.1f}" for phase in PHASES))
    for variant, summary in result["variants"].items():
        if "protocol" in summary:
            checks = ", ".join(f"{k}: {'yes' if v else 'NO'}" for k, v in summary["protocol"]["checks"].items())
            verdict = "may become the default" if summary["protocol"]["may_become_default"] else "stays opt-in"
            paired = summary["paired"]
            if paired.get("unit") == "sb3_epochs":
                mine, theirs = (fmt(x, ".1f") if x is not None else "never" for x in paired["median_sb3_epochs_0.9"])
                median = (
                    f"in SB3 epochs, over seeds {', '.join(map(str, paired['seeds']))} with clocks: "
                    f"median SB3 epochs to 0.9 {mine} against {theirs}"
                )
            else:
                median = (
                    f"over seeds {', '.join(map(str, paired['seeds']))}: median epoch to 0.9 "
                    f"{fmt(paired['median_epoch_0.9'][0])} against {fmt(paired['median_epoch_0.9'][1])}"
                )
            over = (
                f"{median}, "
                f"{paired['failed_0.9'][0]} against {paired['failed_0.9'][1]} failed, "
                f"mean success{' (over SB3 epochs)' if paired.get('unit') == 'sb3_epochs' else ''} "
                f"lower in {paired['pairs_with_lower_mean']}"
                if paired["seeds"]
                else "no paired seeds"
            )
            lines.append(f"\n{variant} vs {result['baseline']} ({over}): {checks} -> {verdict}")
            if "note" in summary["protocol"]:
                lines.append(f"({summary['protocol']['note']})")
    return "\n".join(lines)


# Env steps to 0.9 test success published for these tasks, read off spitis/mrl's benchmark plots
# (DDPG+HER, 8 envs, 3 seeds, futureactual relabelling; ../shared/REFERENCE.md): marked on the figure.
PUBLISHED_0_9: dict[str, tuple[float, str]] = {
    "FetchPush-v4": (270_000, "spitis/mrl: 0.9 at ~0.27M"),
    "FetchPickAndPlace-v4": (550_000, "spitis/mrl: 0.9 at ~0.55M"),
}


def plot(result: dict[str, Any], out: Path, env_id: str | None = None) -> Any:
    """Test success against wall time and against env steps, one line a run, a colour a variant; the
    published env steps to 0.9 for ``env_id`` (PUBLISHED_0_9), where known, as a marked point. Saved
    to ``out``; returns the matplotlib figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (by_wall, by_steps) = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (variant, summary) in enumerate(result["variants"].items()):
        for j, e in enumerate(summary["seeds"].values()):
            style = {"color": colors[i % len(colors)], "alpha": 0.8, "label": variant if j == 0 else None}
            by_wall.plot([w / 60 for w in e["wall"]], e["curve"], **style)
            if e.get("env_steps"):  # each epoch's own count (episodes that end early make epochs unequal)
                by_steps.plot([x / 1e6 for x in e["env_steps"]], e["curve"], **style)
    if env_id in PUBLISHED_0_9:
        steps, label = PUBLISHED_0_9[env_id]
        (star,) = by_steps.plot([steps / 1e6], [0.9], marker="*", ms=14, color="black", ls="none", label=label)
        by_steps.legend(handles=[star], loc="lower right")  # the variants' colours: the left panel's legend
    for ax, xlabel in ((by_wall, "wall time (min)"), (by_steps, "env steps (millions)")):
        ax.axhline(0.9, color="grey", lw=0.8, ls="--")
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
    by_wall.set_ylabel("test success rate")
    by_wall.legend()
    if env_id:
        fig.suptitle(env_id)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    return fig


def main(clock: Clock | None = None) -> int:
    """The benchmark's command line; ``clock`` times an SB3 epoch (needed unless --no-train)."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("spec", type=Path, help="sweep spec of the variants and seeds (e.g. time-to-solve-push.toml)")
    parser.add_argument("--baseline", required=True, help="the variant the others are compared with")
    parser.add_argument("--no-train", action="store_true", help="only analyse the runs that exist")
    parser.add_argument(
        "--extra", nargs="*", default=[], metavar="VARIANT/sSEED=PATH",
        help="finished runs made elsewhere (a run directory or its progress.csv); the spec's runs for them go last",
    )  # fmt: skip
    parser.add_argument("--clock-env", default="FetchPush-v4", help="env of the SB3 reference epoch")
    parser.add_argument("--variants", nargs="+", help="train only these variants (the analysis covers every run)")
    parser.add_argument("--seeds", nargs="+", type=int, help="train only these seeds (in the spec's order)")
    parser.add_argument("-o", "--out", type=Path, default=Path("runs/time-to-solve"), help="OUT.json, OUT.png")
    args = parser.parse_args()
    clocks_file = args.out.with_suffix(".clocks.json")
    clocks: dict[str, Any] = json.loads(clocks_file.read_text()) if clocks_file.exists() else {}

    def save() -> None:
        clocks_file.parent.mkdir(parents=True, exist_ok=True)
        clocks_file.write_text(json.dumps(clocks, indent=1))

    extras: dict[tuple[str, int], Path] = {}
    for item in args.extra:
        name, _, path = item.partition("=")
        variant, _, seed = name.rpartition("/s")
        extras[(variant, int(seed))] = Path(path) / "progress.csv" if Path(path).is_dir() else Path(path)
    if not args.no_train:
        run_sweep(
            args.spec, clocks, args.clock_env, save, set(extras),
            set(args.variants) if args.variants else None, set(args.seeds) if args.seeds else None, clock,
        )  # fmt: skip
    spec = sweep.load(args.spec, log=lambda line: None)
    runs: dict[str, dict[int, list[dict[str, float]]]] = {}
    run_clocks: dict[str, dict[int, Any]] = {}
    budget = max((r.target for r in spec.runs), default=0)
    unfinished = set()
    for run in spec.runs:
        if (run.variant, run.seed) in extras and not run.finished():
            continue  # the finished run made elsewhere stands until the sweep's own one has finished
        if (run.out / "progress.csv").exists():
            runs.setdefault(run.variant, {})[run.seed] = read_progress(run.out / "progress.csv")
            if not run.finished():
                unfinished.add((run.variant, run.seed))
            if run.name in clocks:
                run_clocks.setdefault(run.variant, {})[run.seed] = clocks[run.name]
    for (variant, seed), path in extras.items():  # the sweep's own finished run wins
        if seed not in runs.get(variant, {}):
            rows = read_progress(path)
            if not rows:
                parser.error(f"--extra {variant}/s{seed}: {path} has no epochs")
            runs.setdefault(variant, {})[seed] = rows
    result = analyse(runs, run_clocks, args.baseline, budget, frozenset(unfinished), spec.in_sb3_epochs)
    result["spec"], result["clocks_s"] = str(args.spec), clocks
    text = table(result)
    print(text)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(result, indent=1))
    args.out.with_suffix(".md").write_text(text + "\n")
    plot(result, args.out.with_suffix(".png"), spec.runs[0].env_id if spec.runs else None)
    print(f"wrote {args.out.with_suffix('.json')}, .md and .png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
