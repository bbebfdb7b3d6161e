"""Re-evaluate every exported policy under a results tree, as a user would: ``herkit.load_policy`` on
each ``policy.pt``, deterministic episodes on fresh seeds, beside the last test success of the run's
``progress.csv`` (the epoch the policy was exported from). Prints a table and writes JSON.

    .venv/bin/python scripts/evaluate_results.py docs/results/paper --episodes 100 \\
        --json docs/results/paper/evaluation.json

With ``--merge`` the JSON file keeps its other runs: evaluate one new run and add it (or replace its
old entry) without replaying every policy again. Runs are then named relative to the JSON file's
directory, so that the names match however deep ``root`` is:

    .venv/bin/python scripts/evaluate_results.py docs/results/paper/FetchSlide-v4/TD3-HER/s2 \\
        --episodes 100 --json docs/results/paper/evaluation.json --merge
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


META = ("episodes", "seed")


def meta_mismatch(saved: dict, new: dict) -> str | None:
    """Why ``new`` cannot be merged into ``saved`` (other episodes or seed), or None if it can."""
    if all(saved.get(k) == new[k] for k in META):
        return None
    return (
        f"{' and '.join(f'{k} {saved.get(k)}' for k in META)} in the file, "
        f"{' and '.join(f'{k} {new[k]}' for k in META)} now; evaluate all runs again without --merge"
    )


def merge_runs(saved: dict, new: dict) -> dict:
    """``new`` with the runs of ``saved`` that ``new`` does not name, sorted by path part by part.

    Both must come from the same number of episodes and the same seed: mixing them would make one
    file's rates incomparable, so that is a ValueError, not a silent overwrite."""
    if why := meta_mismatch(saved, new):
        raise ValueError(why)
    names = {r["run"] for r in new["runs"]}
    runs = [r for r in saved["runs"] if r["run"] not in names] + list(new["runs"])
    return {**new, "runs": sorted(runs, key=lambda r: r["run"].split("/"))}


def run_name(run: Path, root: Path, json_path: Path | None, merge: bool) -> str:
    """The run's name in the table: relative to ``root``, or to the JSON file's directory if merging."""
    base = json_path.resolve().parent if merge and json_path else root.resolve()
    try:
        return run.resolve().relative_to(base).as_posix()
    except ValueError:
        raise ValueError(f"{run} is not under {base}, where {json_path} names its runs") from None


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("root", type=Path, help="a directory holding RUN/policy.pt files (searched recursively)")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=20261214, help="evaluation seed (salted apart from training)")
    parser.add_argument("--json", type=Path, default=None, help="where to write the results")
    parser.add_argument(
        "--merge",
        action="store_true",
        help="keep the other runs already in --json (same episodes and seed); runs named relative to its directory",
    )
    args = parser.parse_args()
    if args.merge and args.json is None:
        parser.error("--merge needs --json")
    saved = json.loads(args.json.read_text()) if args.merge and args.json.exists() else None
    if saved is not None and (why := meta_mismatch(saved, {"episodes": args.episodes, "seed": args.seed})):
        print(f"error: {args.json}: {why}", file=sys.stderr)
        return 2

    from herkit.lab.evaluate import evaluate
    from herkit.runtime.policies import load_policy

    policies = sorted(args.root.rglob("policy.pt"))
    if not policies:
        print(f"no policy.pt under {args.root}", file=sys.stderr)
        return 2
    try:
        names = [run_name(path.parent, args.root, args.json, args.merge) for path in policies]
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    results = []
    print(f"| run | epoch | test success in training | evaluated ({args.episodes} episodes) | 95% CI | s |")
    print("|---|---|---|---|---|---|")
    for path, name in zip(policies, names):
        run = path.parent
        start = time.perf_counter()
        r = evaluate(load_policy(path), args.episodes, seed=args.seed)
        seconds = time.perf_counter() - start
        last = last_test_success(run / "progress.csv")
        entry = {"run": name, **r.to_dict(), "seconds": round(seconds, 1)}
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
        out = {"episodes": args.episodes, "seed": args.seed, "runs": results}
        if saved is not None:
            out = merge_runs(saved, out)
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
