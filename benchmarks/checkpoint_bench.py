"""Size and time of a full checkpoint with a full replay buffer (default: 1e6 FetchPush transitions).

    python benchmarks/checkpoint_bench.py [--env FetchPush-v4] [--transitions 1000000] [--json out.json]

Fills the buffer with random episodes of the env's shapes, then times what a
training run does at each epoch end: the buffer snapshot (.npz + sha256) and
latest.pt (networks, optimisers, normalisers, RNGs), and the load of both.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from herkit.core.config import make_config
from herkit.runtime import checkpoint
from herkit.runtime.trainer import Trainer


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="FetchPush-v4")
    parser.add_argument("--transitions", type=int, default=1_000_000)
    parser.add_argument("--dir", default=None, help="where to write (default: a temp dir)")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        config = make_config({"env_id": args.env, "buffer_size": args.transitions, "device": "cpu"})
        trainer = Trainer(config, Path(tmp) / "run", echo=lambda s: None)
        buf, rng = trainer.buffer, np.random.default_rng(0)
        for array in buf.data.values():
            array[:] = rng.standard_normal(array.shape, dtype=np.float32)
        buf.n_stored = buf.capacity
        in_ram = sum(a.nbytes for a in buf.data.values())
        start = time.perf_counter()
        trainer.save_checkpoint()
        save_s = time.perf_counter() - start
        ckpt = Path(tmp) / "run" / "checkpoints"
        sizes = {p.name: p.stat().st_size for p in ckpt.iterdir() if p.suffix in (".pt", ".npz")}
        start = time.perf_counter()
        state = checkpoint.load(ckpt / "latest.pt")
        checkpoint.load_arrays(ckpt / state["buffer"]["file"], state["buffer"]["sha256"])
        load_s = time.perf_counter() - start
    result = {
        "env": args.env,
        "transitions": buf.capacity * buf.spec.horizon,
        "buffer_ram_mb": in_ram / 1e6,
        "files_mb": {k: v / 1e6 for k, v in sizes.items()},
        "save_s": save_s,
        "load_s": load_s,
    }
    print(f"{args.env}: buffer of {result['transitions']:,} transitions, {in_ram / 1e6:.0f} MB in RAM")
    for name, mb in result["files_mb"].items():
        print(f"  {name:<28} {mb:8.1f} MB")
    print(f"  save (snapshot + sha256 + latest.pt, fsynced): {save_s:.2f} s; load and verify: {load_s:.2f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
