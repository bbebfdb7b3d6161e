#!/usr/bin/env bash
# Keep a finished time-to-solve run in git and redo the protocol's table over every committed run:
# what a session does when a run of benchmarks/time_to_solve.py finishes on a machine that may not
# last (its run directory and its clocks file are outside the repository).
#   bash scripts/time_to_solve_report.sh NAME SWEEP_OUT CLOCKS BASELINE KEY [KEY ...]
#   bash scripts/time_to_solve_report.sh push ../herkit-exp/runs/sweeps/time-to-solve-push \
#       /tmp/tts/push.clocks.json fp32 FetchPush-v4/td3-single/s3
#   bash scripts/time_to_solve_report.sh NAME --table BASELINE [AS]   # only redo the table and figure
#   (AS: the table against another baseline, e.g. `push --table tqc-bf16h-b20 push-vs-fast` writes
#   docs/benchmarks/time-to-solve-push-vs-fast.{md,json} and no figure)
# NAME: the spec experiments/time-to-solve-NAME.toml, whose runs live in docs/results/time-to-solve-NAME
# (clocks.json there) and whose table goes to docs/benchmarks/time-to-solve-NAME.{md,json} and
# docs/figures/time-to-solve-NAME.png. CLOCKS: the -o OUT.clocks.json file the benchmark wrote; its
# entries for the KEYs are merged into the committed clocks. The analysis (--no-train) runs on the
# committed runs restored into a scratch directory, so it reads exactly what git holds.
set -euo pipefail
cd "$(dirname "$0")/.."
usage() { sed -n 2,15p "$0"; exit 2; }
if [ $# -ge 3 ] && [ "$2" = --table ]; then
  [ $# -le 4 ] || usage
  name=$1 baseline=$3 as=${4:-$1}; set --
else
  [ $# -ge 5 ] || usage
  name=$1 as=$1 sweep=$2 clocks=$3 baseline=$4; shift 4
fi
root=$PWD results=docs/results/time-to-solve-$name py="$PWD/.venv/bin/python"
extra=()
[ "$name" = push ] && extra=(--extra "fp32/s1=$root/docs/results/push-td3-w4-progress.csv")  # seed 1's fp32 run predates the benchmark
for key in "$@"; do
  OMP_NUM_THREADS=1 "$py" scripts/results_store.py collect "$sweep" "$results" --run "$key"
done
[ $# -eq 0 ] || "$py" - "$clocks" "$results/clocks.json" "$@" <<'PY'
import json, sys
from herkit.lab.solve import merge_clocks
new, committed, keys = json.load(open(sys.argv[1])), sys.argv[2], sys.argv[3:]
clocks = json.load(open(committed))
missing = [k for k in keys if k not in new]
if missing:
    sys.exit(f"time_to_solve_report: no clock for {', '.join(missing)} in {sys.argv[1]}")
clocks = merge_clocks(clocks, new, keys)  # a resumed run keeps its first part's timing
open(committed, "w").write(json.dumps(clocks, indent=1) + "\n")
print(f"clocks of {', '.join(keys)} -> {committed}")
PY
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
cp -r experiments "$scratch/"
"$py" scripts/results_store.py restore "$results" "$scratch/runs/sweeps/time-to-solve-$name" > /dev/null
for csv in $(cd "$results" && find . -name progress.csv); do  # restore skips unfinished runs: the table lists them
  run=$(dirname "$csv") dest="$scratch/runs/sweeps/time-to-solve-$name/$(dirname "$csv")"
  [ -e "$dest/progress.csv" ] || { mkdir -p "$dest"; cp "$results/$run"/* "$dest/"; }
done
cp "$results/clocks.json" "$scratch/out.clocks.json"
(cd "$scratch" && PYTHONPATH="$root/benchmarks" OMP_NUM_THREADS=1 "$py" "$root/benchmarks/time_to_solve.py" \
  "experiments/time-to-solve-$name.toml" --baseline "$baseline" --no-train "${extra[@]}" -o out)
cp "$scratch/out.json" "docs/benchmarks/time-to-solve-$as.json"
cp "$scratch/out.md" "docs/benchmarks/time-to-solve-$as.md"
if [ "$as" = "$name" ]; then
  cp "$scratch/out.png" "docs/figures/time-to-solve-$name.png"
  echo "wrote docs/benchmarks/time-to-solve-$name.{md,json}, docs/figures/time-to-solve-$name.png"
else
  echo "wrote docs/benchmarks/time-to-solve-$as.{md,json}"
fi
