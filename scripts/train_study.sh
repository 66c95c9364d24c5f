#!/usr/bin/env bash
# The training runs behind models/: every shipped model from its recipe (recipes/*.toml) and seed, two at a time
# with one torch thread each (2 cores). Resumable: a run whose model folder has a checkpoint continues with
# --resume. Logs in runs/NAME.log.
set -uo pipefail
cd "$(dirname "$0")/.."
run() {  # model folder name, recipe, seed
  local resume=""
  [ -f "models/$1/checkpoints/LATEST" ] && resume="--resume"
  /usr/bin/time -f "%e s wall" .venv/bin/dmarl train --recipe "$2" --seed "$3" --out "models/$1" $resume \
    > "runs/$1.log" 2>&1
}
mkdir -p runs
run case4 case4 0 & run case1 case1 0 & wait
run case2 case2 0 & run case3 case3 0 & wait
run case4_seed1 case4 1 & run case4_seed2 case4 2 & wait
run case4_plain case4_plain 0 & wait
run case5_mates case5_mates 0 & run case5_mates_seed1 case5_mates 1 & wait
run case5_mates_seed2 case5_mates 2
