#!/usr/bin/env bash
# The main job, set-up included: every baseline on the 25 test maps; table printed, JSON and pictures in out/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/dmarl baselines --out out "$@"
