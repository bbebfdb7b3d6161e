"""Re-evaluate every exported policy under a results tree, as a user would: ``herkit.load_policy`` on
each ``policy.pt``, deterministic episodes on fresh seeds, beside the last test success of the run's
``progress.csv`` (the epoch the policy was exported from). Prints a table and writes JSON.

    .venv/bin/python scripts/evaluate_results.py docs/results/paper --episodes 100 \\
        --json docs/results/paper/evaluation.json
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path


def last_test_success(progress: Path) -> tuple[int, float] | None:
    """(epoch, test success) of the last row of a progress.csv, or None if there is none."""
    if not progress.exists():
        return None
    rows = list(csv.DictReader(progress.open()))
    if not rows:
        return None
    return int(rows[-1]["epoch"]), float(rows[-1]["test/success_rate"])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("root", type=Path, help="a directory holding RUN/policy.pt files (searched recursively)")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=20261214, help="evaluation seed (salted apart from training)")
    parser.add_argument("--json", type=Path, default=None, help="where to write the results")
    args = parser.parse_args()

    from herkit import load_policy
    from herkit.evaluate import evaluate

    policies = sorted(args.root.rglob("policy.pt"))
    if not policies:
        print(f"no policy.pt under {args.root}", file=sys.stderr)
        return 2
    results = []
    print(f"| run | epoch | test success in training | evaluated ({args.episodes} episodes) | 95% CI | s |")
    print("|---|---|---|---|---|---|")
    for path in policies:
        run = path.parent
        start = time.perf_counter()
        r = evaluate(load_policy(path), args.episodes, seed=args.seed)
        seconds = time.perf_counter() - start
        last = last_test_success(run / "progress.csv")
        entry = {"run": str(run.relative_to(args.root)), **r.to_dict(), "seconds": round(seconds, 1)}
        if last is not None:
            entry.update({"epoch": last[0], "training_test_success": last[1]})
        results.append(entry)
        epoch, trained = (str(last[0]), f"{last[1]:.3f}") if last else ("-", "-")
        print(
            f"| {entry['run']} | {epoch} | {trained} | {r.success_rate:.3f} ({r.successes}/{r.episodes}) | "
            f"[{r.ci95_low:.3f}, {r.ci95_high:.3f}] | {seconds:.0f} |",
            flush=True,
        )
    if args.json:
        args.json.write_text(json.dumps({"episodes": args.episodes, "seed": args.seed, "runs": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
