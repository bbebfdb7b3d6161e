"""The learner's thread count on a quiet and on a shared machine (issue 33).

One FetchPush paper epoch per worker (50 cycles of 2 episodes and 40 updates at batch 256, 10 test
episodes) with ``--threads`` at the machine's cores, at 1, and unset (herkit's default: chosen each
epoch by timing both, herkit.runtime.threads); first on a quiet machine, then beside one busy process
(a Python spin loop, as a user's other work). The settings alternate within each condition and the
table gives each one's time against the fixed cores' count of the same condition, as ratios.

    python benchmarks/threads_bench.py --json docs/benchmarks/threads.json
    python benchmarks/threads_bench.py --cycles 20 --repeats 2
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from herkit.core.machine import available_cores

SPIN = "while True: pass"


def time_epoch(threads: int | None, cycles: int, seed: int) -> dict[str, Any]:
    from herkit.core.config import make_config
    from herkit.runtime.trainer import Trainer

    settings = {"env_id": "FetchPush-v4", "workers": 1, "epochs": 1, "cycles": cycles, "seed": seed}
    config = make_config({**settings, "device": "cpu", "save_buffer": False, "threads": threads})
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(config, Path(tmp) / "run", echo=lambda s: None)
        start = time.perf_counter()
        row = trainer.run()[-1]
        seconds = time.perf_counter() - start
    return {"seconds": seconds, "learner_s": row.get("time/learner_s"), "threads_used": row.get("time/threads")}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cycles", type=int, default=50, help="cycles of the epoch (50: the paper's)")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    cores = available_cores()
    settings: list[tuple[str, int | None]] = [(f"threads {cores}", cores), ("threads 1", 1), ("default (auto)", None)]
    results: list[dict[str, Any]] = []
    for condition in ("quiet", "beside a busy process"):
        busy = subprocess.Popen([sys.executable, "-c", SPIN]) if condition != "quiet" else None
        try:
            for repeat in range(args.repeats):
                for name, threads in settings:
                    timed = time_epoch(threads, args.cycles, args.seed + repeat)
                    results.append({"condition": condition, "setting": name, "repeat": repeat, **timed})
                    print(f"{condition:>22}  {name:<15} {timed['seconds']:6.1f} s", flush=True)
        finally:
            if busy is not None:
                busy.kill()
                busy.wait()
    table = []
    for condition in ("quiet", "beside a busy process"):
        base = statistics.median(
            r["seconds"] for r in results if r["condition"] == condition and r["setting"] == settings[0][0]
        )
        for name, _ in settings:
            runs = [r for r in results if r["condition"] == condition and r["setting"] == name]
            seconds = statistics.median(r["seconds"] for r in runs)
            learner = statistics.median(r["learner_s"] for r in runs)
            used = sorted({r["threads_used"] for r in runs})
            table.append({"condition": condition, "setting": name, "seconds": round(seconds, 1),
                          "learner_s": round(learner, 1), "vs_cores": round(seconds / base, 2),
                          "threads_used": used})  # fmt: skip
    where = platform.processor() or platform.machine()
    print(f"\nFetchPush-v4, 1 worker, {args.cycles} cycles, {cores} cores ({where})")
    print(f"{'condition':<22} {'setting':<15} {'epoch s':>8} {'learner s':>10} {'vs cores':>9}  threads used")
    for row in table:
        print(f"{row['condition']:<22} {row['setting']:<15} {row['seconds']:>8} {row['learner_s']:>10} "
              f"{row['vs_cores']:>9}  {row['threads_used']}")  # fmt: skip
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        info = {"cycles": args.cycles, "cores": cores, "repeats": args.repeats, "machine": platform.platform()}
        args.json.write_text(json.dumps({"info": info, "table": table, "runs": results}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
