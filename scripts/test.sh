#!/usr/bin/env bash
# Set up (if needed), lint, type-check, and run the whole test suite. With arguments, one pytest run with them (e.g. -m "not ros").
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
if [ $# -gt 0 ]; then
  .venv/bin/mypy  # the type checker over src/ (pyproject.toml: [tool.mypy])
  exec .venv/bin/python -m pytest -q "$@"
fi
# The whole suite as two pytest processes at once: the tests that start DDS processes (marker `ros`) one after
# another in one, as they run alone (a launch's timeouts allow one other busy core beside it), and the pure cores in
# the other, with the colcon build and the Ray clusters (markers `colcon`, `cluster`: they mostly compute). A launch
# mostly waits (discovery, lockstep, timeouts), so the second core is otherwise idle.
half() {
  local name=$1
  shift
  .venv/bin/python -m pytest -q --durations=8 "$@" 2>&1 | sed -u "s/^/[$name] /"
}
half ros -m "ros and not colcon and not cluster" &
ros=$!
half cores -m "not ros or colcon or cluster" &
cores=$!
# the type checker over src/ (pyproject.toml: [tool.mypy]) beside them: half a minute of one core on a fresh cache
.venv/bin/mypy 2>&1 | sed -u "s/^/[mypy] /" &
types=$!
status=0
wait "$ros" || status=1
wait "$cores" || status=1
wait "$types" || status=1
exit "$status"
