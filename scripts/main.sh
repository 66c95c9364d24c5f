#!/usr/bin/env bash
# The main job, set-up included: the best shipped policy (models/case5_mates: learned frontier selection,
# fewest steps of the shipped policies on the test maps and on the paired maps, README) deployed as one simulator
# process and one process per agent over loopback DDS on test map 0, recorded to a new rosbag2 bag folder
# (out/launch/rosbag2_<time>, as `ros2 bag record` names one). Results in out/launch/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/dmarl launch --policy models/case5_mates --out out/launch --record "out/launch/rosbag2_$(date -u +%Y_%m_%d-%H_%M_%S)" "$@"
