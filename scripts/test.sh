#!/usr/bin/env bash
# The whole test suite: the unit tier, the integration tier (real CLI runs) and the learning tier
# (real FetchReach training).
#   bash scripts/test.sh                 # everything (what CI runs)
#   bash scripts/test.sh -m unit         # the fast tier only (under a minute)
#   bash scripts/test.sh -m integration  # CLI runs: tiny trainings, signals, resume, sweeps
set -euo pipefail
cd "$(dirname "$0")/.."
exec .venv/bin/python -m pytest "$@"
