"""Time one learner update (paper networks) on random data: learner, device, precision, batch.

    python benchmarks/update_bench.py                          # td3 on cpu, fp32 and bf16, batch 256 and 1024
    python benchmarks/update_bench.py --device cuda --precision fp32 bf16 --batch 256 1024
    python benchmarks/update_bench.py --threads 1 --json out.json
    python benchmarks/update_bench.py --algo td3 sac tqc tqc-autograd --precision fp32 --batch 1024
    python benchmarks/update_bench.py --algo td3 tqc --n-step 1 3 --precision bf16-hidden --batch 1024
    python benchmarks/update_bench.py --algo td3 tqc --precision fp32 --batch 256 1024 --profile 20
    python benchmarks/update_bench.py --algo tqc --precision fp32 --batch 1024 \
        --variants '' n_quantiles=13 hidden_size=128 hidden_size=128,n_quantiles=13

``tqc-autograd`` is TQC with its quantile Huber loss written as plain autograd ops (the formula,
as herkit had it before the fused loss): the alternative to ``tqc`` in the same run. ``--n-step``:
multi-step targets (a random window of N states per transition: the target nets run on N x batch rows).
``--variants``: learner settings to time side by side (comma-separated KEY=VALUE, as ``herkit train``
takes them; '' is the default learner), e.g. TQC's quantile count or the hidden width (issue 33's levers).

Prints ms per update with the spread over repeats, alternating the configurations
(the machine is noisy), and writes JSON. On CUDA it synchronises around each timed block.

Each row also has the update's matmul work (GFLOP, counted by ``torch.utils.flop_counter`` on the
update itself: the forward and backward matmuls of every net, so it scales with the batch) and the
rate it ran at, as a fraction of what the device does on the nets' own largest matmul timed in
the same repeats: the critics' hidden layer, ``baddbmm`` of (critics, batch, hidden) x (critics,
hidden, hidden), in the precision's dtype for the hidden layers. A fraction near 1 says the update is
bound by its arithmetic: only less of it (fewer updates, a smaller batch, narrower nets) makes it
cheaper; a small one says overhead (per-op dispatch, the elementwise ops) is the lever.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

from herkit.agents import losses
from herkit.agents.base import LearnerBase, TensorBatch, TensorWindow, make_learner
from herkit.core.config import make_config, resolve
from herkit.core.envs import EnvSpec

PUSH = EnvSpec("FetchPush-v4", obs_dim=25, goal_dim=3, action_dim=4, max_action=1.0, horizon=50)


def random_batch(
    batch: int, device: torch.device, demo_rows: int = 0, n_step: int = 1, obs: int = 28, action: int = 4
) -> TensorBatch:
    """Random learner inputs of ``obs`` values (observation and goal; FetchPush's 28 unless given) and actions."""
    g = torch.Generator().manual_seed(0)
    is_demo = None
    if demo_rows:
        is_demo = torch.zeros(batch, dtype=torch.bool)
        is_demo[batch - demo_rows :] = True
    window = None
    if n_step > 1:
        window = TensorWindow(
            inputs=torch.randn(batch, n_step, obs, generator=g).to(device),
            reward=(-torch.randint(0, 2, (batch, n_step), generator=g).float()).to(device),
            steps=torch.randint(1, n_step + 1, (batch,), generator=g).to(device),
            terminal=torch.zeros(batch, device=device),
            weights=losses.n_step_weights(n_step, "lambda", 0.7).to(device),
        )
    return TensorBatch(
        inputs=torch.randn(batch, obs, generator=g).to(device),
        next_inputs=torch.randn(batch, obs, generator=g).to(device),
        action=(torch.rand(batch, action, generator=g) * 2 - 1).to(device),
        reward=(-torch.randint(0, 2, (batch,), generator=g).float()).to(device),
        is_demo=is_demo.to(device) if is_demo is not None else None,
        window=window,
    )


FUSED_QUANTILE_HUBER_LOSS = losses.quantile_huber_loss


def time_calls(call, n: int, device: torch.device) -> float:
    """ms per call of ``call`` over ``n`` calls, synchronising around them on CUDA."""
    if device.type == "cuda":
        torch.cuda.synchronize()
    start = time.perf_counter()
    for _ in range(n):
        call()
    if device.type == "cuda":
        torch.cuda.synchronize()
    return (time.perf_counter() - start) / n * 1e3


def time_updates(learner: LearnerBase, batch: TensorBatch, n: int, device: torch.device, algo: str = "td3") -> float:
    losses.quantile_huber_loss = (  # type: ignore[assignment]
        losses.quantile_huber_loss_autograd if algo == "tqc-autograd" else FUSED_QUANTILE_HUBER_LOSS
    )
    return time_calls(lambda: learner.update(batch), n, device)


def update_flops(learner: LearnerBase, batch: TensorBatch, algo: str = "td3") -> float:
    """Matmul FLOPs of one update, averaged over ``policy_delay`` updates (TD3's actor steps every second)."""
    n = learner.config.policy_delay
    counter = FlopCounterMode(display=False)
    with counter:
        time_updates(learner, batch, n, batch.inputs.device, algo)
    return counter.get_total_flops() / n


def hidden_matmul(critics: int, batch: int, hidden: int, dtype: torch.dtype, device: torch.device):
    """The critics' hidden layer as the update runs it (``EnsembleLinear``), and its FLOPs."""
    g = torch.Generator().manual_seed(0)
    bias, x, w = (torch.randn(*shape, generator=g).to(device, dtype) for shape in
                  ((critics, 1, hidden), (critics, batch, hidden), (critics, hidden, hidden)))  # fmt: skip
    return (lambda: torch.baddbmm(bias, x, w)), 2.0 * critics * batch * hidden * hidden


MATMULS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm")
RELU = ("aten::clamp_min", "aten::relu", "aten::threshold_backward")


def time_shares(learner: LearnerBase, batch: TensorBatch, n: int, algo: str = "td3") -> dict[str, float]:
    """Where ``n`` updates spend their time, as fractions of the profiled total: the matmuls (forward and
    backward), ReLU (forward and backward), TQC's quantile Huber loss (the whole fused function) and the rest."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        time_updates(learner, batch, n, batch.inputs.device, algo)
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    matmul = sum(e.self_cpu_time_total for e in events if e.key in MATMULS)
    relu = sum(e.self_cpu_time_total for e in events if e.key in RELU)
    loss = sum(e.cpu_time_total for e in events if e.key == "_QuantileHuber")
    return {"matmul": matmul / total, "relu": relu / total, "quantile_loss": loss / total,
            "other": (total - matmul - relu - loss) / total}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--algo", nargs="+", default=["td3"], choices=("td3", "ddpg", "sac", "tqc", "tqc-autograd"))
    parser.add_argument("--precision", nargs="+", default=["fp32", "bf16"])
    parser.add_argument("--batch", type=int, nargs="+", default=[256, 1024])
    parser.add_argument("--updates", type=int, default=100, help="updates per timed block")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--warmup", type=int, default=20, help="untimed updates per configuration first")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--demos", action="store_true", help="half of each batch demo rows (BC + Q-filter)")
    parser.add_argument("--n-step", type=int, nargs="+", default=[1], help="multi-step targets over N states")
    parser.add_argument(
        "--variants", nargs="+", default=[""], metavar="KEY=VALUE[,KEY=VALUE]",
        help="learner settings to time side by side, e.g. --variants '' n_quantiles=13 hidden_size=128 "
        "('' is the default learner; a setting here overrides --precision's and --n-step's)",
    )  # fmt: skip
    parser.add_argument("--json", default=None)
    parser.add_argument(
        "--profile", type=int, default=0, metavar="N",
        help="also profile N updates of each configuration and print where their time goes (matmuls, ReLU, "
        "TQC's quantile loss, the rest; shares of the host's profiled time, so on CUDA the launch time only)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)
    device = torch.device(args.device)
    variants = {v: dict(kv.split("=", 1) for kv in v.split(",") if kv) for v in args.variants}
    cases = [
        (a, p, b, n, v)
        for b in args.batch for p in args.precision for a in args.algo for n in args.n_step for v in variants
    ]  # fmt: skip
    learners, batches, flops, matmul_of = {}, {}, {}, {}
    matmuls: dict[tuple, tuple] = {}  # (critics, batch, hidden, dtype) -> (call, FLOPs)
    for case in cases:
        algo, precision, batch, n_step, variant = case
        overrides = {
            "algo": algo.removesuffix("-autograd"),
            "precision": precision,
            "n_step": n_step,
            **({"demos": "x"} if args.demos else {}),
            **variants[variant],
        }
        cfg = resolve(make_config(overrides), PUSH.horizon)
        learners[case] = make_learner(PUSH, cfg.agent, device, seed=0, demos=cfg.demos if args.demos else None)
        batches[case] = random_batch(batch, device, batch // 2 if args.demos else 0, n_step)
        time_updates(learners[case], batches[case], args.warmup, device, algo)  # warm-up
        flops[case] = update_flops(learners[case], batches[case], algo)
        dtype = torch.float32 if cfg.agent.precision == "fp32" else torch.bfloat16  # auto resolved
        key = (cfg.agent.n_critics, batch, cfg.agent.hidden_size, dtype)
        if key not in matmuls:
            matmuls[key] = hidden_matmul(*key, device)
            time_calls(matmuls[key][0], args.warmup, device)
        matmul_of[case] = key
    times: dict[tuple[str, str, int, int, str], list[float]] = {c: [] for c in cases}
    matmul_times: dict[tuple, list[float]] = {key: [] for key in matmuls}
    for _ in range(args.repeats):
        for case in cases:
            times[case].append(time_updates(learners[case], batches[case], args.updates, device, case[0]))
        for key in matmul_times:
            matmul_times[key].append(time_calls(matmuls[key][0], args.updates, device))
    print(
        f"update on {device} ({torch.get_num_threads()} threads), ms per update, median of "
        f"{args.repeats} x {args.updates}{' (half demo rows)' if args.demos else ''}; ratio: this / the first "
        "learner's (first --n-step's, first --variants'); the update's matmul GFLOP, its rate, and that rate "
        "over the hidden layer's matmul alone (the same shape and dtype, timed in the same repeats)"
    )

    def label(case: tuple) -> str:  # what tells the case apart beyond learner, precision and batch
        steps = f" n-step {case[3]}" if len(args.n_step) > 1 else ""
        return steps + (f" {case[4] or 'default'}" if len(args.variants) > 1 else "")

    rows = []
    for case, ms in times.items():
        algo, precision, batch, n_step, variant = case
        first = statistics.median(times[(args.algo[0], precision, batch, args.n_step[0], args.variants[0])])
        key = matmul_of[case]
        matmul_ms = statistics.median(matmul_times[key])
        rate = flops[case] / statistics.median(ms) / 1e6  # GFLOP/s
        matmul_rate = matmuls[key][1] / matmul_ms / 1e6
        row = {
            "algo": algo,
            "precision": precision,
            "batch": batch,
            "n_step": n_step,
            "variant": variant,
            "median_ms": statistics.median(ms),
            "min_ms": min(ms),
            "max_ms": max(ms),
            "ratio_to_first": statistics.median(ms) / first,
            "gflop": flops[case] / 1e9,
            "gflop_per_s": rate,
            "hidden_matmul_gflop_per_s": matmul_rate,
            "fraction_of_hidden_matmul": rate / matmul_rate,
        }
        rows.append(row)
        print(
            f"  {algo:<12} {precision:<11} batch {batch:>5}{label(case)}: {row['median_ms']:7.2f} ms  "
            f"(min {row['min_ms']:.2f}, max {row['max_ms']:.2f})  {row['ratio_to_first']:.2f}x  "
            f"{row['gflop']:.2f} GFLOP at {rate:.0f} GFLOP/s = {rate / matmul_rate:.2f} of the hidden matmul's "
            f"{matmul_rate:.0f}"
        )
    if args.profile:
        print(f"where {args.profile} updates spend their time (torch.profiler, self CPU time)")
        for row, case in zip(rows, times):
            shares = time_shares(learners[case], batches[case], args.profile, case[0])
            row["time_shares"] = shares
            print(f"  {case[0]:<12} {case[1]:<11} batch {case[2]:>5}{label(case)}: " + ", ".join(
                f"{name.replace('_', ' ')} {share:.0%}" for name, share in shares.items()))  # fmt: skip
    if args.json:
        meta = {
            "device": str(device),
            "threads": torch.get_num_threads(),
            "torch": torch.__version__,
            "algos": args.algo,
            "demos": args.demos,
        }
        if device.type == "cuda":
            meta["gpu"] = torch.cuda.get_device_name(device)
        Path(args.json).write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
