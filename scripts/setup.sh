#!/usr/bin/env bash
# Create .venv with the pinned requirements and the seven workspace packages (editable). Idempotent:
# a stamp keyed on requirements.txt and the setup files skips the work when nothing changed.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
log=.venv/setup.log
# `dmarl launch --hosts` (and its tests) builds network namespaces with ip and nft
if ! command -v nft >/dev/null || ! command -v ip >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq iproute2 nftables) >>"$log" 2>&1 \
      || { cat "$log"; exit 1; }
  else
    echo "setup: ip or nft is missing (apt-get install iproute2 nftables); dmarl launch --hosts needs both" >&2
  fi
fi
stamp=.venv/.dmarl-setup
want=$(cat requirements.txt src/*/setup.py src/*/setup.cfg | sha256sum | cut -d' ' -f1)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  exit 0
fi
.venv/bin/python -m pip install --quiet -r requirements.txt >>"$log" 2>&1 || { cat "$log"; exit 1; }
.venv/bin/python -m pip install --quiet --no-deps --no-build-isolation \
  -e src/dmarl_core -e src/dmarl_msgs_py -e src/dmarl_sim -e src/dmarl_agent -e src/dmarl_train \
  -e src/dmarl_bringup -e src/dmarl_tools >>"$log" 2>&1 || { cat "$log"; exit 1; }
# the compiled frontier kernels (numba caches them beside the source): no later run pays the compilation
.venv/bin/python -m dmarl_agent.frontier_scan >>"$log" 2>&1 || { cat "$log"; exit 1; }
echo "$want" > "$stamp"
