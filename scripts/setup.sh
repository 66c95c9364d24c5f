#!/usr/bin/env bash
# Create .venv with the pinned requirements (requirements/dev.txt: the robot's, the workstation's, training's and
# the development tools) and the seven workspace packages (editable), then compile the frontier kernels. Says what
# it does as it goes (the full log: .venv/setup.log). Idempotent: a stamp keyed on the requirements and the setup
# files skips the work when nothing changed.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
UV_VERSION=0.9.30  # the installer of the requirements (not a requirement of the project)
PACKAGES=(dmarl_core dmarl_msgs_py dmarl_sim dmarl_agent dmarl_train dmarl_bringup dmarl_tools)
start=$SECONDS
say() { echo "setup: $* ($((SECONDS - start)) s)" >&2; }
if [ ! -x .venv/bin/python ]; then
  say "creating .venv with $("$PY" --version 2>&1)"
  "$PY" -m venv .venv
fi
log=.venv/setup.log
# `dmarl launch --hosts` (and its tests) builds network namespaces with ip and nft, and carries DDS between them
# over WireGuard (wireguard-go: userspace, through /dev/net/tun; wg: its keys and peers)
if ! command -v nft >/dev/null || ! command -v ip >/dev/null || ! command -v wireguard-go >/dev/null \
    || ! command -v wg >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    say "installing Debian's iproute2, nftables, wireguard-go and wireguard-tools (dmarl launch --hosts)"
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends iproute2 \
      nftables wireguard-go wireguard-tools) >>"$log" 2>&1 || { tail -40 "$log"; exit 1; }
  else
    echo "setup: ip, nft, wireguard-go or wg is missing (apt-get install iproute2 nftables wireguard-go" \
      "wireguard-tools); dmarl launch --hosts needs them" >&2
  fi
fi
stamp=.venv/.dmarl-setup
want=$(cat requirements/*.txt src/*/setup.py src/*/setup.cfg scripts/setup.sh | sha256sum | cut -d' ' -f1)
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  exit 0
fi
say "installing torch (the CPU build pip takes from this disk)"
.venv/bin/python -m pip install --progress-bar off "$(grep -h '^torch==' requirements/robot.txt)" >>"$log" 2>&1 \
  || { tail -40 "$log"; exit 1; }
# uv installs the rest (Ray, the ROS 2 wheels, ...) in parallel: a minute less than pip on a fresh machine. torch is
# installed first, by pip: uv does not look for wheels on this disk, and keeps the torch it finds. The bytecode is
# compiled now, as pip does: where PYTHONDONTWRITEBYTECODE is set, every process would compile Ray's and rclpy's
# modules again at each start (seconds per node).
say "installing the other pinned requirements (requirements/dev.txt) with uv"
if .venv/bin/python -m pip install --progress-bar off "uv==$UV_VERSION" >>"$log" 2>&1; then
  .venv/bin/uv pip install --no-cache --compile-bytecode --python .venv/bin/python -r requirements/dev.txt \
    >>"$log" 2>&1 \
    || { tail -40 "$log"; exit 1; }
else
  say "uv is not available; installing with pip instead"
  .venv/bin/python -m pip install --progress-bar off -r requirements/dev.txt >>"$log" 2>&1 || { tail -40 "$log"; exit 1; }
fi
say "installing the workspace packages ${PACKAGES[*]} (editable)"
editable=()
for pkg in "${PACKAGES[@]}"; do editable+=(-e "src/$pkg"); done
.venv/bin/python -m pip install --quiet --no-deps --no-build-isolation "${editable[@]}" >>"$log" 2>&1 \
  || { tail -40 "$log"; exit 1; }
.venv/bin/python -m compileall -q src >>"$log" 2>&1 || true  # the workspace's own bytecode, for the same reason
# the compiled frontier kernels (numba caches them beside the source): no later run pays the compilation
say "compiling the frontier kernels (numba)"
.venv/bin/python -m dmarl_agent.frontier_scan >>"$log" 2>&1 || { tail -40 "$log"; exit 1; }
echo "$want" > "$stamp"
say "done: $(du -sh .venv | cut -f1) in .venv"
