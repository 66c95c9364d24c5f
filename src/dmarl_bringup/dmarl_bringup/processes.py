"""The processes of a run: the installed executables, starting them with their logs, where each one runs, and
stopping them (on their own, then SIGTERM, then SIGKILL)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from dmarl_msgs_py import ros

from .spec import LaunchError
from .watcher import Watcher


def _spawn(command: list[str], log_path: Path, env: dict, cwd: Path | None = None,
           pass_fds: tuple[int, ...] = ()) -> subprocess.Popen:
    log = open(log_path, "wb")
    return subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=env, cwd=cwd,
                            pass_fds=pass_fds)


def installed_executable(package: str, executable: str | None = None) -> Path:
    """The console script `ros2 run PACKAGE EXECUTABLE` starts (EXECUTABLE defaults to PACKAGE):
    lib/PACKAGE/EXECUTABLE of the sourced colcon install that holds the package (the ament index), else of this
    interpreter's prefix, else the one pip put beside it."""
    executable = executable or package
    candidates = []
    try:
        from ament_index_python.packages import get_package_prefix

        candidates.append(Path(get_package_prefix(package)) / "lib" / package / executable)
    except (ImportError, LookupError, ValueError, OSError):
        pass  # not in a sourced install (no AMENT_PREFIX_PATH, or the package is not in it)
    candidates += [Path(sys.prefix) / "lib" / package / executable, Path(sys.executable).with_name(executable)]
    for candidate in candidates:
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return candidate
    raise LaunchError(f"no installed executable {executable} of {package} (looked at "
                      f"{', '.join(map(str, candidates))}): run scripts/setup.sh or `colcon build`")


def _netns_of(pid: int) -> str:
    try:
        return os.readlink(f"/proc/{pid}/ns/net")
    except OSError:
        return "gone"


def _stop_after_end(watcher: Watcher, procs: dict[str, subprocess.Popen], grace: float = 10.0) -> list[str]:
    """On hosts, where a robot waits long for a silent simulator (a radio dropout is not the end, and no message
    may order it to stop): once each present agent has acted on the final observation (it holds the final map),
    the launcher stops it, as an operator would. Returns the agents it stopped."""
    final = int(watcher.status["step"])
    present = [f"agent_{k}" for k in range(len(procs) - 1) if k not in watcher.status.get("absent", [])]
    waiting = lambda name: procs[name].poll() is None and watcher.acted.get(name, -1) < final  # noqa: E731
    ros.spin_until(watcher.executor, lambda: not any(waiting(name) for name in present), grace)
    stopped = []
    for name in present:
        if procs[name].poll() is None and not waiting(name):
            procs[name].send_signal(signal.SIGTERM)
            stopped.append(name)
    return stopped


def _stop_all(procs: dict[str, subprocess.Popen], grace: float, not_waited: tuple[str, ...] | list[str] = ()) -> None:
    """Give each process `grace` seconds to end on its own (none to those `not_waited`), then SIGTERM, SIGKILL."""
    end = time.monotonic() + grace
    for name, p in procs.items():
        while name not in not_waited and p.poll() is None and time.monotonic() < end:
            time.sleep(0.05)
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    end = time.monotonic() + 5
    for p in procs.values():
        try:
            p.wait(timeout=max(0.1, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
