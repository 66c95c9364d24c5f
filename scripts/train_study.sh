#!/usr/bin/env bash
# The training runs behind models/: the four reward cases (seed 0), case 4 with seeds 1 and 2, the plain
# variant and the frontier-selection seeds (case 4, case 5, case 5 with ghosts and with teammates' windows, three
# each), each with the same budget, two at a time with one torch thread each (2 cores). Resumable: a run
# whose model folder has a checkpoint continues with --resume.
set -uo pipefail
cd "$(dirname "$0")/.."
STEPS=${STEPS:-1280000}
run() {  # name, extra args...
  local name=$1; shift
  local resume=""
  [ -f "models/$name/checkpoints/LATEST" ] && resume="--resume"
  /usr/bin/time -f "%e s wall" .venv/bin/dmarl train --total-steps "$STEPS" --threads 1 --out "models/$name" \
    $resume "$@" > "runs/$name.log" 2>&1
}
mkdir -p runs
run case4 --case 4 --seed 0 & run case1 --case 1 --seed 0 & wait
run case2 --case 2 --seed 0 & run case3 --case 3 --seed 0 & wait
run case4_seed1 --case 4 --seed 1 & run case4_seed2 --case 4 --seed 2 & wait
run case4_plain --case 4 --seed 0 --layout plain --no-masks --no-memory --no-comm-without-gain-is-stay --no-eval-at-end &
wait
# learned frontier selection (docs/training.md): one shared actor, mixed teams, MinPos warm start, then evolution
# strategies on how far the actor trusts the heuristics' candidates (--es-search)
frontier() {  # name, seed
  STEPS=633600 run "$1" --seed "$2" --action-space frontier --team-sizes 2,4,8 --imitation-iterations 6 \
    --num-worlds 8 --horizon 400 --no-comm-without-gain-is-stay --hidden 64 --lr 2e-4 --critic-lr 5e-4 \
    --gamma 0.95 --frontier-learner es --es-pairs 4 --es-sigma 0.5 --es-lr 0.15 \
    --es-search is_nearest,is_minpos,is_utility_pick,stay,comm --eval-interval 4 --checkpoint-interval 2
}
frontier case4_frontier 0 & frontier case4_frontier_seed1 1 & wait
frontier case4_frontier_seed2 2
# the same with the team reward (case 5, scored undiscounted), targets held up to 8 steps and a teacher that
# communicates every 5 steps (the schedule scripts/comm_schedule.py --set validation picked)
frontier5() {  # name, seed
  STEPS=633600 run "$1" --seed "$2" --action-space frontier --team-sizes 2,4,8 --imitation-iterations 6 \
    --num-worlds 8 --horizon 400 --no-comm-without-gain-is-stay --hidden 64 --lr 2e-4 --critic-lr 5e-4 \
    --case 5 --gamma 1.0 --hold-steps 8 --teacher-comm-period 5 --frontier-learner es --es-pairs 4 --es-sigma 0.5 \
    --es-lr 0.15 --es-search is_nearest,is_minpos,is_utility_pick,stay,comm --eval-interval 4 --checkpoint-interval 2
}
frontier5 case5_frontier 0 & frontier5 case5_frontier_seed1 1 & wait
frontier5 case5_frontier_seed2 2
# the same with the utility candidate's ties broken at random, ghosts of the teammates out of range (20 steps; both
# picked on the validation maps with scripts/candidate_rules.py) and a teacher that takes the utility candidate
frontier5g() {  # name, seed
  STEPS=633600 run "$1" --seed "$2" --action-space frontier --team-sizes 2,4,8 --imitation-iterations 6 \
    --num-worlds 8 --horizon 400 --no-comm-without-gain-is-stay --hidden 64 --lr 2e-4 --critic-lr 5e-4 \
    --case 5 --gamma 1.0 --hold-steps 8 --teacher-comm-period 5 --teacher-target utility --ghost-steps 20 --random-ties \
    --frontier-learner es --es-pairs 4 --es-sigma 0.5 --es-lr 0.15 \
    --es-search is_nearest,is_minpos,is_utility_pick,stay,comm --eval-interval 4 --checkpoint-interval 2
}
frontier5g case5_ghosts 0 & frontier5g case5_ghosts_seed1 1 & wait
frontier5g case5_ghosts_seed2 2
# the same, where the cells in the sensing window of a teammate seen in range count as the team's and the teacher
# communicates when a teammate arrives in range (the actor's arrival input; both picked with
# scripts/candidate_rules.py on the validation maps)
frontier5m() {  # name, seed
  STEPS=633600 run "$1" --seed "$2" --action-space frontier --team-sizes 2,4,8 --imitation-iterations 6 \
    --num-worlds 8 --horizon 400 --no-comm-without-gain-is-stay --hidden 64 --lr 2e-4 --critic-lr 5e-4 \
    --case 5 --gamma 1.0 --hold-steps 8 --teacher-comm-period 0 --teacher-target utility --ghost-steps 20 \
    --random-ties --mate-windows --frontier-learner es --es-pairs 4 --es-sigma 0.5 --es-lr 0.15 \
    --es-search is_nearest,is_minpos,is_utility_pick,stay,comm --eval-interval 4 --checkpoint-interval 2
}
frontier5m case5_mates 0 & frontier5m case5_mates_seed1 1 & wait
frontier5m case5_mates_seed2 2
