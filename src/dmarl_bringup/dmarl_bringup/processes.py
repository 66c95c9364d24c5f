"""The processes of a run: the installed executables, starting them with their logs, where each one runs, and
stopping them (on their own, then SIGTERM, then SIGKILL)."""

from __future__ import annotations

import os
import re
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


STACK_HEADER = re.compile(r"^(Current thread|Thread) 0x", re.M)  # a thread's stack in a faulthandler dump


def where_stuck(proc: subprocess.Popen, log_path: Path, wait: float = 1.0) -> str:
    """What a process that is still running but silent is doing, for a start-up failure's report: the CPU time it
    has used since it started, its kernel state and wait channel, and (for an agent, whose main registers
    faulthandler on SIGUSR1, which makes it write its threads' stacks to its log) its main thread's innermost
    frame and the project's own innermost three (innermost first). A process that has not registered the handler yet is
    ended by SIGUSR1: call this only on processes about to be stopped."""
    try:
        stat = Path(f"/proc/{proc.pid}/stat").read_text()
        fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (comm) ": state is field 3 of stat(5)
        ticks = os.sysconf("SC_CLK_TCK")
        cpu = (int(fields[11]) + int(fields[12])) / ticks
        age = float(Path("/proc/uptime").read_text().split()[0]) - int(fields[19]) / ticks
        wchan = Path(f"/proc/{proc.pid}/wchan").read_text().strip() or "-"
    except (OSError, ValueError, IndexError):
        return "gone before it could be asked"
    state = {"R": "running", "S": "sleeping", "D": "in uninterruptible wait"}.get(fields[0], f"state {fields[0]}")
    seen = log_path.stat().st_size if log_path.exists() else 0
    proc.send_signal(signal.SIGUSR1)
    end, dump, frames = time.monotonic() + wait, "", []
    while time.monotonic() < end:
        time.sleep(0.1)
        try:
            with open(log_path, "rb") as log:
                log.seek(seen)
                grown = log.read().decode(errors="replace")
        except OSError:
            break
        if grown == dump and STACK_HEADER.search(dump):
            break  # the whole dump is written
        dump = grown
    lines = dump.splitlines()
    heads = [i for i, line in enumerate(lines) if STACK_HEADER.match(line)]
    if heads:  # faulthandler lists the newest thread first: the main thread's frames come last
        for line in lines[heads[-1] + 1 :]:
            if not line.startswith("  File "):
                break
            frames.append(_frame(line))
    if not frames:
        return f"{cpu:.1f} CPU-s in {age:.0f} s, {state} ({wchan}); no stack dumped (it had not reached its main)"
    ours = [f for f in frames if f.startswith("dmarl_")][:3]  # the project's innermost calls, innermost first
    where = frames[0] + (f", in {' < '.join(ours)}" if ours and ours[0] != frames[0] else "")
    return f"{cpu:.1f} CPU-s in {age:.0f} s, {state} ({wchan}) at {where}"


def _frame(line: str) -> str:
    """'  File "/x/dmarl_agent/agent_node.py", line 386 in handshake' -> 'dmarl_agent/agent_node.py:386 handshake'
    (the package folder and file, where the line names one)."""
    match = re.match(r'\s*File "(.*)", line (\d+) in (.*)', line)
    if not match:
        return line.strip()
    path = Path(match[1])
    return f"{path.parent.name}/{path.name}:{match[2]} {match[3]}"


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
