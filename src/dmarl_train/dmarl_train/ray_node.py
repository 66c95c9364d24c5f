"""Ray's own `ray` command (start, stop, status, ...) with every node kept on loopback: `dmarl ray start --head
--port 6379 --node-ip-address 127.0.0.1 ...`, then `dmarl ray start --address 127.0.0.1:6379 ...` for a second
raylet on the same machine.

Plain `ray start --node-ip-address 127.0.0.1` replaces 127.0.0.1 by the machine's first interface address (Ray
expects other machines to connect). With RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 it keeps loopback and binds nothing
else, but its CLI then refuses to start a worker node; this entry lifts only that refusal. Between real machines
use plain `ray start` with their addresses (docs/training.md).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

from dmarl_msgs_py.ros import loopback_environment

from .workers import RAY_ENVIRONMENT, TOKEN_VARIABLES, cluster_token

DEFAULT_TEMP_DIR = "/tmp/ray"  # Ray's own default --temp-dir


def option_value(args: list[str], name: str) -> str | None:
    """The value of `--name VALUE` or `--name=VALUE` in a command line, else None."""
    for i, arg in enumerate(args):
        if arg == name and i + 1 < len(args):
            return args[i + 1]
        if arg.startswith(name + "="):
            return arg.split("=", 1)[1]
    return None


def provide_token(args: list[str]) -> None:
    """`ray start` under token auth needs the cluster's token, which Ray does not make: a head makes it in its
    temp folder (mode 0600) unless RAY_AUTH_TOKEN(_PATH) names one; a node that joins takes the one in the same
    temp folder on this machine, or the one RAY_AUTH_TOKEN(_PATH) names."""
    if not args or args[0] != "start" or any(os.environ.get(name) for name in TOKEN_VARIABLES):
        return
    folder = Path(option_value(args, "--temp-dir") or DEFAULT_TEMP_DIR)
    if "--head" in args:
        path = cluster_token(folder)
        os.environ["RAY_AUTH_TOKEN_PATH"] = str(path)
        print(f"dmarl ray: the cluster's token is {path}; every process that joins needs "
              f"RAY_AUTH_TOKEN_PATH={path} (or its content in RAY_AUTH_TOKEN)", file=sys.stderr)
    elif (folder / "auth_token").is_file():
        os.environ["RAY_AUTH_TOKEN_PATH"] = str(folder / "auth_token")
    else:
        raise SystemExit(f"dmarl ray start: no cluster token in {folder}; set RAY_AUTH_TOKEN_PATH to the file the "
                         "head printed (`dmarl ray start --head`), or RAY_AUTH_TOKEN to its content")


def main(argv: list[str] | None = None) -> int:
    for key, value in RAY_ENVIRONMENT.items():
        os.environ.setdefault(key, value)
    args = sys.argv[1:] if argv is None else argv
    provide_token(args)
    from ray._private import ray_constants
    from ray.scripts import scripts

    constants = {k: v for k, v in vars(ray_constants).items() if not k.startswith("__")}
    scripts.ray_constants = SimpleNamespace(**{**constants, "ENABLE_RAY_CLUSTER": True})  # type: ignore[assignment]
    sys.argv = ["ray", *args]
    try:
        scripts.main()
    except SystemExit as done:
        return int(done.code or 0)
    return 0


def cluster_processes(temp_dir: str | Path, address: str) -> list[int]:
    """PIDs of the processes of the cluster at `address` (host:port of its head) whose nodes were started with
    --temp-dir `temp_dir`: those that name their session folder under it or the address (GCS, raylets, monitors,
    the client server, workers) and their children (the raylets' agents)."""
    markers = (str(temp_dir).encode(), f"={address}".encode())
    parent, named = {}, set()
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit() or int(proc.name) == os.getpid():
            continue
        try:
            state, ppid = (proc / "stat").read_text().rsplit(")", 1)[1].split()[:2]
            if state == "Z":  # exited, waiting for its parent to reap it: nothing left to stop
                continue
            parent[int(proc.name)] = int(ppid)
            cmdline = (proc / "cmdline").read_bytes()
            if any(m in cmdline for m in markers):
                named.add(int(proc.name))
        except (OSError, ValueError, IndexError):
            continue
    found, grew = set(named), True
    while grew:
        more = {pid for pid, ppid in parent.items() if ppid in found and pid not in found}
        found |= more
        grew = bool(more)
    return sorted(found)


def stop_cluster(temp_dir: str | Path, address: str, grace_s: float = 1.0) -> list[int]:
    """Stop the processes of that one cluster (SIGTERM, then SIGKILL after `grace_s`), not any other Ray on the
    machine as `ray stop` would. Returns the PIDs still alive after it (none, unless they cannot be killed)."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in cluster_processes(temp_dir, address):
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + grace_s
        while cluster_processes(temp_dir, address) and time.monotonic() < deadline:
            time.sleep(0.1)
    return cluster_processes(temp_dir, address)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class LoopbackCluster:
    """A Ray cluster of `nodes` raylets on this machine, all on 127.0.0.1 (`with LoopbackCluster(2) as c:
    ... c.address`): a head and nodes - 1 more joined to it, each with `cpus` CPUs, each started by this module's
    `ray start`; on exit exactly its own processes are stopped."""

    def __init__(self, nodes: int = 2, cpus: int = 1, object_store_bytes: int = 256 * 2**20):
        self.nodes, self.cpus, self.object_store_bytes = nodes, cpus, object_store_bytes
        self.temp_dir = tempfile.mkdtemp(prefix="dmarl-ray-")
        self.address = f"127.0.0.1:{free_port()}"
        self.token_path = cluster_token(self.temp_dir)  # its own token; a driver joins with RAY_AUTH_TOKEN_PATH
        self.token_before: str | None = None

    def _ray_start(self, *args: str) -> None:
        command = [sys.executable, "-m", "dmarl_train.ray_node", "start", "--node-ip-address", "127.0.0.1",
                   "--num-cpus", str(self.cpus), "--temp-dir", self.temp_dir,
                   "--object-store-memory", str(self.object_store_bytes), "--disable-usage-stats", *args]
        done = subprocess.run(command, capture_output=True, text=True, timeout=120,
                              env={**loopback_environment(), **RAY_ENVIRONMENT,
                                   "RAY_AUTH_TOKEN_PATH": str(self.token_path)})
        if done.returncode != 0:
            raise RuntimeError(f"ray start {' '.join(args)} failed:\n{done.stdout[-2000:]}{done.stderr[-2000:]}")

    def _start_head(self, attempts: int = 2) -> None:
        """The head node. Ray gives its raylet a fixed 30 s to register with the GCS; on a loaded machine (two
        cores, other processes busy) it may miss that: its processes are then stopped and it is started again."""
        for attempt in range(attempts):
            try:
                self._ray_start("--head", "--port", self.address.split(":")[1], "--include-dashboard", "false",
                                "--ray-client-server-port", str(free_port()))
                return
            except RuntimeError as exc:
                if "timed out during startup" not in str(exc) or attempt == attempts - 1:
                    raise
                print(f"dmarl: the Ray head at {self.address} missed Ray's start-up deadline (a busy machine); "
                      "starting it again", file=sys.stderr)
                stop_cluster(self.temp_dir, self.address)
                self.address = f"127.0.0.1:{free_port()}"

    def __enter__(self) -> LoopbackCluster:
        self.token_before = os.environ.get("RAY_AUTH_TOKEN_PATH")
        os.environ["RAY_AUTH_TOKEN_PATH"] = str(self.token_path)  # this process's drivers join with it
        try:
            self._start_head()
            for _ in range(self.nodes - 1):
                self._ray_start("--address", self.address)
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *_exc) -> None:
        if self.token_before is None:
            os.environ.pop("RAY_AUTH_TOKEN_PATH", None)
        else:
            os.environ["RAY_AUTH_TOKEN_PATH"] = self.token_before
        left = stop_cluster(self.temp_dir, self.address)
        if left:
            raise RuntimeError(f"the Ray cluster at {self.address} left processes {left} running")
        shutil.rmtree(self.temp_dir, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
