"""Does a change alter learning? Test-success curves of a baseline and a variant, side by side.

    python benchmarks/learning_equality.py --baseline runs/fp32-s1 runs/fp32-s2 \\
        --variant runs/bf16-s1 runs/bf16-s2 --labels fp32 bf16 --epochs 10 -o docs/figures/eq.png

Prints per-epoch means, the mean over epochs (area under the curve) per seed, and the verdict:
the variant's per-seed AUCs are compared with the baseline's seed-to-seed spread (with 2 seeds
per side this can only detect large effects; it is a sanity check, not a significance test).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from herkit.lab import results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline", nargs="+", required=True)
    parser.add_argument("--variant", nargs="+", required=True)
    parser.add_argument("--labels", nargs=2, default=["baseline", "variant"])
    parser.add_argument("--epochs", type=int, default=None, help="compare the first N epochs")
    parser.add_argument("--metric", default="test/success_rate")
    parser.add_argument("-o", "--out", required=True, help="figure (.png/.svg/.pdf); a .json beside it")
    args = parser.parse_args(argv)
    runs = []
    for label, paths in zip(args.labels, (args.baseline, args.variant), strict=True):
        for run in results.find_runs(paths):
            rows = run.rows[: args.epochs] if args.epochs else run.rows
            runs.append(dataclasses.replace(run, variant=label, rows=rows))
    data = results.curves(runs, args.metric)
    results.plot(data, Path(args.out), args.metric)
    env = next(iter(data))
    auc = {label: [float(np.nanmean(s)) for s in data[env][label].per_seed] for label in args.labels}

    def first_at(curve: np.ndarray, level: float = 0.5) -> int | None:
        hits = np.flatnonzero(np.asarray(curve) >= level)
        return int(hits[0]) + 1 if hits.size else None

    half = {label: [first_at(s) for s in data[env][label].per_seed] for label in args.labels}
    print(f"{env}, {args.metric}, first {args.epochs or 'all'} epochs")
    for label in args.labels:
        c = data[env][label]
        print(f"  {label:<10} seeds {c.seeds}: mean per epoch " + " ".join(f"{v:.3f}" for v in c.center))
        print(f"  {'':<10} mean over epochs per seed: " + ", ".join(f"{a:.3f}" for a in auc[label]))
        print(f"  {'':<10} first epoch >= 0.5 per seed: " + ", ".join(str(e or "-") for e in half[label]))
    base, var = np.asarray(auc[args.labels[0]]), np.asarray(auc[args.labels[1]])
    spread = max(float(base.max() - base.min()), float(var.max() - var.min()), 1e-9)
    gap = abs(float(var.mean() - base.mean()))
    verdict = "within seed noise" if gap <= spread else "differs by more than the seed-to-seed spread"
    print(f"  gap of the mean AUCs {gap:.3f} vs largest seed-to-seed spread {spread:.3f}: {verdict}")
    Path(args.out).with_suffix(".json").write_text(
        json.dumps(
            {
                "env": env,
                "metric": args.metric,
                "epochs": args.epochs,
                "auc_per_seed": auc,
                "first_epoch_at_half_per_seed": half,
                "gap": gap,
                "spread": spread,
                "verdict": verdict,
                "curves": {k: dataclasses.asdict(v) for k, v in data[env].items()},
            },
            indent=1,
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
