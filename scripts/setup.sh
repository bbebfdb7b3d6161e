#!/usr/bin/env bash
# Create .venv, install herkit with pinned dependencies (CPU torch), then run the
# main job: TD3+HER on FetchReach-v4 for a few epochs.
#   bash scripts/setup.sh            # set up and train
#   SKIP_TRAIN=1 bash scripts/setup.sh   # set up only (CI)
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
# constraints.txt pins torch==2.13.0 (CPU build) and mujoco<3.12 (gymnasium-robotics 1.4.2 breaks on 3.12+).
.venv/bin/python -m pip install --quiet -c constraints.txt -e ".[dev,bench]"
.venv/bin/herkit --version
if [ -z "${SKIP_TRAIN:-}" ]; then
  .venv/bin/herkit train --env FetchReach-v4 --algo td3 --epochs "${EPOCHS:-5}"
fi
