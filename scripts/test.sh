#!/usr/bin/env bash
# The whole test suite: the fast unit tier and the learning tier (real FetchReach training).
#   bash scripts/test.sh                 # everything
#   bash scripts/test.sh -m "not learning"   # unit tier only
set -euo pipefail
cd "$(dirname "$0")/.."
exec .venv/bin/python -m pytest "$@"
