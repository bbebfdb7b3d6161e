#!/usr/bin/env bash
# Everything issue 31's tables say of a finished FetchPickAndPlace or FetchSlide run, and the run kept
# in git: what a session does the moment a run of its queue finishes (the critic's measurement needs
# the run directory's checkpoint, which a fresh machine no longer has).
#   bash scripts/run_report.sh SWEEP_OUT RESULTS KEY [KEY ...]
#   bash scripts/run_report.sh runs/sweeps/td3-pnp docs/results/td3-pnp FetchPickAndPlace-v4/TD3-single/s3
# For each KEY (ENV/VARIANT/sSEED): its curve's numbers (final, 10-epoch block means, first epochs at
# 0.5 and 0.9, mean Q, wall), then collect (progress.csv, config.json, policy.pt into RESULTS/KEY),
# 100 fresh episodes (RESULTS/evaluation.json), the breakdown on 200 episodes (PickAndPlace: lift by
# target height, RESULTS/breakdown.json; Slide: by target distance, RESULTS/slide-breakdown.json),
# PickAndPlace's gripper hold on 40 (RESULTS/gripper_hold.json) and the critic against its policy's
# returns on 40 (RESULTS/q_bias.json). Run from the repository root; the evaluations run one thread
# each, niced, so that the queue's next run keeps its cores.
set -euo pipefail
cd "$(dirname "$0")/.."
[ $# -ge 3 ] || { sed -n 2,13p "$0"; exit 2; }
sweep=$1 results=$2; shift 2
py=".venv/bin/python"
run() { OMP_NUM_THREADS=1 nice -n 10 "$@"; }
for key in "$@"; do
  [ -f "$sweep/$key/progress.csv" ] || { echo "run_report: no $sweep/$key/progress.csv" >&2; exit 1; }
  echo "== $key"
  "$py" - "$sweep/$key/progress.csv" <<'PY'
import statistics, sys
from herkit.lab.solve import first_row_reaching
from herkit.runtime.logger import read_progress
rows = read_progress(sys.argv[1])
s = [r["test/success_rate"] for r in rows]
first = {level: first_row_reaching(rows, level) for level in (0.5, 0.9)}
at = {level: int(row["epoch"]) if row else None for level, row in first.items()}
blocks = " / ".join(f"{statistics.fmean(s[i:i + 10]):.4g}" for i in range(0, len(s), 10))
print(f"epochs {len(rows)}  final {s[-1]:.3f}  10-epoch block means {blocks}")
print(f"0.5 first at {at[0.5]}  0.9 first at {at[0.9]}  mean Q {rows[-1]['q/mean']:.2f}  wall {rows[-1]['wall_s']:.0f} s")
PY
  run "$py" scripts/results_store.py collect "$sweep" "$results" --run "$key"
  run "$py" scripts/evaluate_results.py "$results/$key" --episodes 100 --json "$results/evaluation.json" --merge
  case $key in
    FetchPickAndPlace-*)
      run "$py" scripts/pnp_breakdown.py "$results/$key/policy.pt" --episodes 200 --json "$results/breakdown.json"
      run "$py" scripts/gripper_hold.py "$results/$key/policy.pt" --episodes 40 --json "$results/gripper_hold.json" ;;
    FetchSlide-*)
      run "$py" scripts/slide_breakdown.py "$results/$key/policy.pt" --episodes 200 --json "$results/slide-breakdown.json" ;;
    *) echo "run_report: no breakdown for ${key%%/*} (FetchPickAndPlace or FetchSlide)" >&2 ;;
  esac
  run "$py" scripts/q_bias.py "$sweep/$key" --episodes 40 --json "$results/q_bias.json"
done
