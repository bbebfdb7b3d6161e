"""Reading finished runs and summarising them: learning curves across seeds and report tables.

A *run* is a directory with ``progress.csv`` and ``config.json``. Runs are
grouped by env and *variant* (the sweep's variant name when a sweep made the
run, else ``ALGO+HER``, with ``+demos`` when it trained on demos, and the worker
count); seeds of one variant are aggregated epoch by epoch.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from herkit.core.errors import HerkitError
from herkit.runtime.logger import read_progress

# Two-sided 95% Student t quantiles by degrees of freedom (1..30); beyond, the normal 1.96.
_T95 = [
    12.706,
    4.303,
    3.182,
    2.776,
    2.571,
    2.447,
    2.365,
    2.306,
    2.262,
    2.228,
    2.201,
    2.179,
    2.160,
    2.145,
    2.131,
    2.120,
    2.110,
    2.101,
    2.093,
    2.086,
    2.080,
    2.074,
    2.069,
    2.064,
    2.060,
    2.056,
    2.052,
    2.048,
    2.045,
    2.042,
]


class ResultsError(HerkitError, ValueError):
    """No runs found, mixed envs without faceting, an unknown metric (user-facing)."""


def t95(df: int) -> float:
    return _T95[df - 1] if 1 <= df <= len(_T95) else 1.96


@dataclass(frozen=True)
class Run:
    path: Path
    env_id: str
    variant: str
    seed: int
    rows: list[dict[str, float]]


def variant_of(meta: dict[str, Any]) -> str:
    if meta.get("variant"):
        return str(meta["variant"])
    config = meta.get("config", {})
    name = f"{config.get('agent', {}).get('algo', '?').upper()}+HER"
    demos = config.get("demos", {})
    name += "+demos" if demos.get("dataset") or demos.get("demos") else ""  # "demos": the key before it was renamed
    workers = int(config.get("train", {}).get("workers", 1))
    return name + (f" ({workers} workers)" if workers > 1 else " (1 worker)")


def find_runs(paths: list[str | Path]) -> list[Run]:
    """Every run under the given directories (a run directory itself, a sweep, or any tree of runs)."""
    runs = []
    for root in map(Path, paths):
        if not root.exists():
            raise ResultsError(f"no such run or sweep directory: {root}")
        found = [root / "progress.csv"] if (root / "progress.csv").is_file() else sorted(root.rglob("progress.csv"))
        for csv_path in found:
            run_dir = csv_path.parent
            try:
                meta = json.loads((run_dir / "config.json").read_text())
            except (OSError, ValueError):
                continue  # not a herkit run (or one being created)
            rows = read_progress(csv_path)
            if not rows:
                continue
            config = meta.get("config", {})
            info = run_dir / "sweep_run.json"  # written by herkit sweep: names the variant
            if info.is_file():
                meta["variant"] = json.loads(info.read_text()).get("variant")
            runs.append(
                Run(
                    run_dir,
                    config.get("env", {}).get("env_id", "?"),
                    variant_of(meta),
                    int(config.get("train", {}).get("seed", 0)),
                    rows,
                )
            )
    if not runs:
        raise ResultsError(f"no herkit runs (progress.csv with config.json) under {', '.join(map(str, paths))}")
    return runs


@dataclass
class Curve:
    """One variant's curve: x, center (mean or median) and band (95% CI or IQR) across seeds."""

    x: list[float]
    center: list[float]
    low: list[float]
    high: list[float]
    seeds: int
    per_seed: list[list[float]] = field(default_factory=list)


BANDS = ("ci", "iqr", "none")
BAND_TEXT = {"ci": "mean, 95% CI", "iqr": "median, IQR", "none": "mean"}


def is_rate(metric: str) -> bool:
    """Columns that hold a fraction in [0, 1] (success rates, the Q-filter pass share)."""
    return metric.endswith("success_rate") or metric == "demo/q_filter_pass"


def aggregate(values: np.ndarray, band: str, rate: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per column of ``values`` (seeds x points): center and band, ignoring NaN (seeds that stopped early).

    ``band``: ``ci`` (mean, Student-t 95% interval), ``iqr`` (median, interquartile range) or ``none``
    (mean; low and high are the mean). ``rate``: the values are fractions, so the band is clipped to
    [0, 1] (a t-interval over few seeds runs past what a rate can be)."""
    stats = []
    for column in values.T:
        col = column[np.isfinite(column)]
        if col.size == 0:
            stats.append((math.nan, math.nan, math.nan))
        elif band == "iqr":
            q25, q50, q75 = np.percentile(col, [25, 50, 75])
            stats.append((float(q50), float(q25), float(q75)))
        else:  # ci, or none: the mean with no spread
            mean = float(col.mean())
            spread = band == "ci" and col.size > 1
            half = t95(col.size - 1) * float(col.std(ddof=1)) / math.sqrt(col.size) if spread else 0.0
            stats.append((mean, mean - half, mean + half))
    center, low, high = (np.asarray(v) for v in zip(*stats, strict=True))
    if rate:
        low, high = np.clip(low, 0.0, 1.0), np.clip(high, 0.0, 1.0)
    return center, low, high


def curves(
    runs: list[Run], metric: str = "test/success_rate", x: str = "epoch", band: str = "ci", facet: bool = False
) -> dict[str, dict[str, Curve]]:
    """{env: {variant: Curve}}; seeds are aligned by row (epoch), x is the mean over seeds of the x column."""
    x_column = {"epoch": "epoch", "env_steps": "env_steps", "wall": "wall_s"}.get(x)
    if x_column is None:
        raise ResultsError(f"--x must be epoch, env_steps or wall, got {x!r}")
    if band not in BANDS:
        raise ResultsError(f"band must be {', '.join(BANDS)}, got {band!r}")
    envs = sorted({r.env_id for r in runs})
    if len(envs) > 1 and not facet:
        raise ResultsError(f"runs of different envs ({', '.join(envs)}) in one plot; pass --facet for a panel per env")
    out: dict[str, dict[str, Curve]] = {}
    for env in envs:
        for variant in sorted({r.variant for r in runs if r.env_id == env}):
            group = [r for r in runs if r.env_id == env and r.variant == variant]
            if any(metric not in r.rows[0] for r in group):
                columns = ", ".join(sorted(group[0].rows[0]))
                raise ResultsError(f"no column {metric!r} in progress.csv (columns: {columns})")
            length = max(len(r.rows) for r in group)
            values = np.full((len(group), length), np.nan)
            xs = np.full((len(group), length), np.nan)
            for i, r in enumerate(group):
                values[i, : len(r.rows)] = [row[metric] for row in r.rows]
                xs[i, : len(r.rows)] = [row[x_column] for row in r.rows]
            center, low, high = aggregate(values, band, is_rate(metric))
            out.setdefault(env, {})[variant] = Curve(
                x=list(np.nanmean(xs, axis=0)),
                center=list(center),
                low=list(low),
                high=list(high),
                seeds=len(group),
                per_seed=[list(v) for v in values],
            )
    return out


def plot(
    data: dict[str, dict[str, Curve]],
    out: Path,
    metric: str = "test/success_rate",
    x: str = "epoch",
    band: str = "ci",
    per_seed: bool = False,
) -> Path:
    """Draw one panel per env, a line and band per variant; save as .png, .svg or .pdf."""
    if out.suffix not in (".png", ".svg", ".pdf"):
        raise ResultsError(f"figure must be .png, .svg or .pdf, got {out.name}")
    import matplotlib.pyplot as plt

    fig = figure(data, metric, x, band, per_seed)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def figure(data: dict[str, dict[str, Curve]], metric: str, x: str, band: str, per_seed: bool = False):
    """The matplotlib figure ``plot`` saves: per variant its center line (first, with the legend label),
    its band unless ``band`` is ``none``, and with ``per_seed`` each seed's curve as a thin line. A variant
    has one colour in every panel (in order of first appearance), also where a panel lacks some variant."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = list(data)
    variants = list(dict.fromkeys(v for env in envs for v in data[env]))
    colour = {v: f"C{i % 10}" for i, v in enumerate(variants)}  # matplotlib's default cycle, by variant
    fig, axes = plt.subplots(1, len(envs), figsize=(5.2 * len(envs), 3.8), squeeze=False)
    xlabel = {"epoch": "epoch", "env_steps": "env steps", "wall": "wall time (s)"}[x]
    band_text = BAND_TEXT[band] + ("; thin: each seed" if per_seed else "")
    for ax, env in zip(axes[0], envs, strict=True):
        for variant, c in data[env].items():
            line = ax.plot(
                c.x,
                c.center,
                color=colour[variant],
                label=f"{variant} (n={c.seeds})",
                linewidth=1.8 if per_seed else 1.5,
            )[0]
            if c.seeds > 1 and band != "none":
                ax.fill_between(c.x, c.low, c.high, color=line.get_color(), alpha=0.2, linewidth=0)
            if per_seed and c.seeds > 1:
                for values in c.per_seed:
                    ax.plot(c.x, values, color=line.get_color(), alpha=0.45, linewidth=0.7)
        ax.set_title(env)
        if x == "epoch":
            from matplotlib.ticker import MaxNLocator

            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        elif x == "env_steps":
            from matplotlib.ticker import EngFormatter

            ax.xaxis.set_major_formatter(EngFormatter(sep=""))  # 200k, 1M: no run-together digits
        ax.set_xlabel(xlabel)
        ax.set_ylabel(f"{metric} ({band_text})")
        if metric.endswith("success_rate"):
            ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


@dataclass(frozen=True)
class ReportRow:
    env: str
    variant: str
    seeds: int
    final_success: float
    final_ci_low: float
    final_ci_high: float
    first_epoch_50: int | None
    first_epoch_90: int | None
    auc: float
    wall_s: float
    env_steps: float


def report(runs: list[Run], metric: str = "test/success_rate") -> list[ReportRow]:
    """Per env and variant: final success (mean, 95% CI over seeds), first epochs at 50% / 90% of the mean
    curve, area under the mean curve (mean over epochs, so 1.0 = solved from epoch 1), wall time, env steps."""
    rows = []
    data = curves(runs, metric, facet=True)
    for env, variants in data.items():
        for variant, c in variants.items():
            group = [r for r in runs if r.env_id == env and r.variant == variant]
            finals = np.asarray([[r.rows[-1][metric]] for r in group])  # seeds x 1 (each run's last row)
            mean, low, high = (float(v[0]) for v in aggregate(finals, "ci", is_rate(metric)))
            center = np.asarray(c.center)
            epochs = np.asarray(c.x)

            def first(threshold: float, center: np.ndarray = center, epochs: np.ndarray = epochs) -> int | None:
                hit = np.nonzero(center >= threshold)[0]
                return int(round(epochs[hit[0]])) if hit.size else None

            rows.append(
                ReportRow(
                    env=env,
                    variant=variant,
                    seeds=len(group),
                    final_success=mean,
                    final_ci_low=low,
                    final_ci_high=high,
                    first_epoch_50=first(0.5),
                    first_epoch_90=first(0.9),
                    auc=float(np.nanmean(center)),
                    wall_s=float(np.mean([r.rows[-1]["wall_s"] for r in group])),
                    env_steps=float(np.mean([r.rows[-1]["env_steps"] for r in group])),
                )
            )
    return rows


def epochs_of(run: Path) -> tuple[int, int | None]:
    """(epochs in the run directory's progress.csv, epochs its config.json asked for or None)."""
    try:
        done = max(0, len((run / "progress.csv").read_text().strip().splitlines()) - 1)
    except OSError:
        done = 0
    try:
        target = int(json.loads((run / "config.json").read_text())["config"]["train"]["epochs"])
    except (OSError, ValueError, KeyError, TypeError):
        target = None
    return done, target


def finished_since(run: Path) -> bool:
    """Whether the run directory holds a finished run: all the epochs its config asked for, or stopped
    on reaching its ``stop_at_success`` (as ``SweepRun.finished`` counts it). True of a run the sweep
    summary lists as not done but that was resumed with ``herkit train --resume`` outside the sweep,
    and of a time-to-solve run that stopped at 0.9 after 10 of its 30 epochs."""
    done, target = epochs_of(run)
    if target is None:
        return False
    if done >= target:
        return True
    try:
        level = json.loads((run / "config.json").read_text())["config"]["train"].get("stop_at_success")
        rows = read_progress(run / "progress.csv")
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return False
    return level is not None and bool(rows) and rows[-1].get("test/success_rate", math.nan) >= level


def sweep_gaps(paths: list[str | Path]) -> list[str]:
    """Runs a sweep summary (``sweep.json`` in one of ``paths``) lists as not done, with the reason."""
    lines = []
    for root in map(Path, paths):
        summary = root / "sweep.json"
        if not summary.is_file():
            continue
        try:
            runs = json.loads(summary.read_text())["runs"]
        except (OSError, ValueError, KeyError) as exc:
            raise ResultsError(f"{summary} is not a sweep summary: {exc}") from None
        for name, run in runs.items():
            if run.get("state") != "done" and not finished_since(root / name):
                reason = f" ({run['message']})" if run.get("message") else ""
                lines.append(f"- {name}: {run.get('state')}{reason}")
    return lines


def load_reference(path: str | Path) -> dict[tuple[str, str], str]:
    """Published results to show beside a report: a TOML file of ``[ENV] VARIANT = "what was reported"``."""
    import tomllib

    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise ResultsError(f"cannot read the reference numbers {path}: {exc}") from None
    return {(env, variant): str(text) for env, table in data.items() for variant, text in table.items()}


def report_markdown(
    rows: list[ReportRow], gaps: list[str] | None = None, reference: dict[tuple[str, str], str] | None = None
) -> str:
    lines = []
    extra = " paper |" if reference else ""
    for env in dict.fromkeys(r.env for r in rows):
        lines += [
            f"### {env}",
            "",
            "| variant | seeds | final test success (95% CI) | epoch >= 50% | epoch >= 90% | AUC | wall (s) "
            f"| env steps |{extra}",
            "|---|---|---|---|---|---|---|---|" + ("---|" if reference else ""),
        ]
        for r in (r for r in rows if r.env == env):
            ci = (
                f"{r.final_success:.3f} [{r.final_ci_low:.3f}, {r.final_ci_high:.3f}]"
                if r.seeds > 1
                else f"{r.final_success:.3f}"
            )
            lines.append(
                f"| {r.variant} | {r.seeds} | {ci} | {r.first_epoch_50 if r.first_epoch_50 is not None else '-'} | "
                f"{r.first_epoch_90 if r.first_epoch_90 is not None else '-'} | {r.auc:.3f} | {r.wall_s:.0f} | "
                f"{r.env_steps:,.0f} |" + (f" {reference.get((r.env, r.variant), '-')} |" if reference else "")
            )
        lines.append("")
    if gaps:
        lines += ["Runs of the sweep not in the tables:", "", *gaps, ""]
    return "\n".join(lines)
