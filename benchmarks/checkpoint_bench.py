"""Time and peak memory of a checkpoint with a full replay buffer, of loading it, and of a resume.

    python benchmarks/checkpoint_bench.py                                    # FetchPush, 4 workers x 1e6
    python benchmarks/checkpoint_bench.py --workers 1 --transitions 1000000 --json out.json

Builds the run's Trainer (the paper's recipe: 4 workers, each with a 1e6-transition buffer, so the run
holds 4e6), fills the buffer with random episodes of the env's shapes, then times what a run does at
each epoch end (the buffer snapshot, .npz + sha256, and latest.pt with networks, optimisers,
normalisers and RNGs, all fsynced), the load and verification of both, and a whole resume (a new
Trainer restored from the checkpoint, its buffer refilled from the snapshot). Peak memory is the
process's resident set at its highest during each step (Linux: VmHWM, reset before each step), and
the resident set before it (the resume runs in a process of its own, as a real one does). Prints a
table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from herkit.core.config import make_config
from herkit.runtime import checkpoint
from herkit.runtime.state import load_resume_state
from herkit.runtime.trainer import Trainer


def memory_mb() -> tuple[float, float]:
    """(resident set now, its peak since the last reset) in MB, from /proc/self/status."""
    fields = dict(line.split(":", 1) for line in Path("/proc/self/status").read_text().splitlines() if ":" in line)
    return int(fields["VmRSS"].split()[0]) / 1024, int(fields["VmHWM"].split()[0]) / 1024


def reset_peak() -> None:
    Path("/proc/self/clear_refs").write_text("5")  # resets VmHWM to the current resident set


def measured(step: dict, fn) -> object:  # type: ignore[no-untyped-def]
    reset_peak()
    before, _ = memory_mb()
    start = time.perf_counter()
    out = fn()
    step.update(seconds=round(time.perf_counter() - start, 3), rss_before_mb=round(before, 1),
                peak_mb=round(memory_mb()[1], 1))  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="FetchPush-v4")
    parser.add_argument("--workers", type=int, default=4, help="the run's workers (default 4, the paper's)")
    parser.add_argument("--transitions", type=int, default=1_000_000, help="buffer size per worker")
    parser.add_argument("--dir", default=None, help="where to write (default: a temp dir)")
    parser.add_argument("--json", default=None)
    parser.add_argument("--resume-only", metavar="RUN", help=argparse.SUPPRESS)  # the resume, in its own process
    args = parser.parse_args(argv)
    if args.resume_only:
        step: dict = {}

        def resume() -> Trainer:
            saved, state = load_resume_state(Path(args.resume_only))
            return Trainer(saved, Path(args.resume_only), resume_state=state, echo=lambda s: None)

        resumed = measured(step, resume)
        print(json.dumps({**step, "episodes": len(resumed.buffer)}))  # type: ignore[attr-defined]
        return 0
    steps: dict[str, dict] = {"trainer": {}, "fill": {}, "save": {}, "load": {}, "resume": {}}
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        settings = {"env_id": args.env, "workers": args.workers, "buffer_size": args.transitions, "device": "cpu"}
        run = Path(tmp) / "run"
        trainer = measured(steps["trainer"], lambda: Trainer(make_config(settings), run, echo=lambda s: None))
        buf, rng = trainer.buffer, np.random.default_rng(0)

        def fill() -> None:
            for array in buf.data.values():
                array[:] = rng.standard_normal(array.shape, dtype=np.float32)
            buf.length[:] = buf.spec.horizon
            buf.start[:] = np.arange(len(buf.start)) * (buf.spec.horizon + 1)
            buf.n_stored = buf.capacity

        measured(steps["fill"], fill)
        in_ram = sum(a.nbytes for a in buf.data.values())
        measured(steps["save"], trainer.save_checkpoint)
        ckpt = run / "checkpoints"
        sizes = {p.name: p.stat().st_size for p in ckpt.iterdir() if p.suffix in (".pt", ".npz")}

        def load() -> None:
            state = checkpoint.load(ckpt / "latest.pt")
            checkpoint.load_arrays(ckpt / state["buffer"]["file"], state["buffer"]["sha256"])

        measured(steps["load"], load)
        capacity, horizon = buf.capacity, buf.spec.horizon
        # A resume is a new process: measured in one, so that nothing of this one's memory counts.
        out = subprocess.run([sys.executable, __file__, "--resume-only", str(run)], capture_output=True, text=True,
                             check=True).stdout  # fmt: skip
        steps["resume"] = json.loads(out.splitlines()[-1])
        assert steps["resume"]["episodes"] == capacity
    result = {
        "env": args.env,
        "workers": args.workers,
        "transitions": capacity * horizon,
        "buffer_ram_mb": round(in_ram / 1e6, 1),
        "files_mb": {k: round(v / 1e6, 1) for k, v in sizes.items()},
        "steps": steps,
    }
    print(f"{args.env}, {args.workers} workers: a buffer of {result['transitions']:,} transitions, "
          f"{in_ram / 1e6:.0f} MB of arrays")  # fmt: skip
    for name, mb in result["files_mb"].items():
        print(f"  {name:<28} {mb:8.1f} MB on disk")
    print(f"  {'step':<40} {'seconds':>8} {'RSS before':>11} {'peak RSS':>9}")
    labels = {"trainer": "build the run (buffer allocated)", "fill": "fill the buffer (random episodes)",
              "save": "checkpoint: snapshot + sha256 + latest.pt", "load": "load and verify both",
              "resume": "resume: load, new Trainer, buffer refilled"}  # fmt: skip
    for key, step in steps.items():
        print(f"  {labels[key]:<40} {step['seconds']:8.2f} {step['rss_before_mb']:9.0f} MB {step['peak_mb']:6.0f} MB")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
