#!/usr/bin/env bash
# Create .venv with the pinned requirements (requirements/dev.txt: the robot's, the workstation's, training's and
# the development tools) and the seven workspace packages (editable), then compile the frontier kernels. Says what
# it does as it goes (the full log: .venv/setup.log). Idempotent: a stamp keyed on the requirements and the setup
# files skips the work when nothing changed.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
PACKAGES=(dmarl_core dmarl_msgs_py dmarl_sim dmarl_agent dmarl_train dmarl_bringup dmarl_tools)
start=$SECONDS
say() { echo "setup: $* ($((SECONDS - start)) s)" >&2; }
if [ ! -x .venv/bin/python ]; then
  say "creating .venv with $("$PY" --version 2>&1)"
  "$PY" -m venv .venv
fi
log=.venv/setup.log
# `dmarl launch --hosts` (and its tests) builds network namespaces with ip and nft
if ! command -v nft >/dev/null || ! command -v ip >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    say "installing Debian's iproute2 and nftables (dmarl launch --hosts)"
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq iproute2 nftables) >>"$log" 2>&1 \
      || { tail -40 "$log"; exit 1; }
  else
    echo "setup: ip or nft is missing (apt-get install iproute2 nftables); dmarl launch --hosts needs both" >&2
  fi
fi
stamp=.venv/.dmarl-setup
want=$(cat requirements/*.txt src/*/setup.py src/*/setup.cfg | sha256sum | cut -d' ' -f1)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  exit 0
fi
say "installing the pinned requirements (requirements/dev.txt; torch, ray and ROS 2 wheels: minutes on a fresh machine)"
.venv/bin/python -m pip install --progress-bar off -r requirements/dev.txt >>"$log" 2>&1 || { tail -40 "$log"; exit 1; }
say "installing the workspace packages ${PACKAGES[*]} (editable)"
editable=()
for pkg in "${PACKAGES[@]}"; do editable+=(-e "src/$pkg"); done
.venv/bin/python -m pip install --quiet --no-deps --no-build-isolation "${editable[@]}" >>"$log" 2>&1 \
  || { tail -40 "$log"; exit 1; }
# the compiled frontier kernels (numba caches them beside the source): no later run pays the compilation
say "compiling the frontier kernels (numba)"
.venv/bin/python -m dmarl_agent.frontier_scan >>"$log" 2>&1 || { tail -40 "$log"; exit 1; }
echo "$want" > "$stamp"
say "done: $(du -sh .venv | cut -f1) in .venv"
