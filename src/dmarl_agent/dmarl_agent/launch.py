"""`dmarl launch`: the simulator and one OS process per agent on loopback DDS, progress, clean stop, results.

The launcher is itself a node: it follows /exploration_status for progress and, with --record, subscribes to
every topic and writes an MCAP file with ROS 2 schemas. Ctrl-C (or SIGTERM) stops every process cleanly.
It writes DIR/metrics.json (the `dmarl eval` schema, from the simulator), DIR/agent_<k>.json (each agent's
final global map and exchange counters) and DIR/final.png (maps and trajectories).
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from dmarl_msgs_py import topics
from dmarl_msgs_py.msg import AgentAction, OccupancyGrid, PoseStamped, String
from dmarl_msgs_py.node import Node
from dmarl_msgs_py.validate import parse_status
from dmarl_sim.render import run_panels, save_png

from .checkpoint import read_config


class LaunchError(RuntimeError):
    """A launch that could not run or finish; the message says which process and why."""


def _spawn(args: list[str], log_path: Path) -> subprocess.Popen:
    log = open(log_path, "wb")
    return subprocess.Popen([sys.executable, "-m", *args], stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)


def launch(policy: Path, out: Path, agents: int | None = None, test_map: int = 0, map_file: Path | None = None,
           map_seed: int | None = None, record: Path | None = None, domain: int | None = None, horizon: int = 1000,
           seed: int = 0, progress: bool = True, action_timeout: float = 5.0, drop_rate: float = 0.0,
           exchange_timeout: float = 0.5) -> dict:
    if not 0.0 <= drop_rate < 1.0:
        raise LaunchError(f"--drop-rate must be in [0, 1), got {drop_rate}")
    meta = read_config(Path(policy))
    n = meta["num_agents"]
    if agents is not None and agents != n:
        raise LaunchError(f"--agents {agents}: the checkpoint {policy} has actors for {n} agents")
    domain = int(os.environ.get("ROS_DOMAIN_ID", "0")) if domain is None else domain
    out.mkdir(parents=True, exist_ok=True)
    where = (["--map", str(map_file)] if map_file is not None else
             ["--map-seed", str(map_seed)] if map_seed is not None else ["--test-map", str(test_map)])
    env_json = json.dumps(meta["env"])  # the deployed world: the checkpoint's, checked again by every agent
    sim_args = ["dmarl_sim.sim_node", *where, "--env-json", env_json, "--horizon", str(horizon),
                "--seed", str(seed), "--out", str(out / "metrics.json"), "--domain", str(domain),
                "--policy-name", str(policy), "--action-timeout", str(action_timeout)]
    (out / "metrics.json").unlink(missing_ok=True)
    node = Node("dmarl_launch", domain_id=domain)
    node.install_signal_handlers()
    status: dict = {}
    counts = {"messages": 0}
    recorder = None
    if record is not None:
        from dmarl_msgs_py.record import McapRecorder

        recorder = McapRecorder(record)

    def rec(topic):
        def callback(msg):
            counts["messages"] += 1
            if recorder is not None:
                recorder.write(topic, msg, time.time_ns())
        return callback

    def on_status(msg: String) -> None:
        status.update(parse_status(msg.data))
        rec(topics.STATUS)(msg)

    node.create_subscription(String, topics.STATUS, on_status, qos="map")
    if recorder is not None:
        node.create_subscription(OccupancyGrid, topics.MAP, rec(topics.MAP), qos="map")
        for k in range(n):
            for name, typ in ((topics.local_map(k), OccupancyGrid), (topics.transmission_map(k), OccupancyGrid),
                              (topics.pose(k), PoseStamped), (topics.action(k), AgentAction),
                              (topics.global_map(k), OccupancyGrid)):
                node.create_subscription(typ, name, rec(name), qos="record")
    procs = {"sim": _spawn(sim_args, out / "sim.log")}
    for k in range(n):
        procs[f"agent_{k}"] = _spawn(["dmarl_agent.agent_node", "--agent-id", str(k), "--policy", str(policy),
                                      "--env-json", env_json,
                                      "--seed", str(seed), "--out", str(out / f"agent_{k}.json"),
                                      "--domain", str(domain), "--drop-rate", str(drop_rate),
                                      "--exchange-timeout", str(exchange_timeout)],
                                     out / f"agent_{k}.log")
    died: dict[str, int] = {}
    start = time.monotonic()
    shown = -1
    tty = sys.stderr.isatty()
    interrupted = False
    try:
        while procs["sim"].poll() is None:
            node.spin_once(0.1)
            if node.stopping:
                interrupted = True
                break
            for name, p in procs.items():
                if name != "sim" and p.poll() is not None and name not in died and not status.get("done"):
                    died[name] = p.returncode
                    node.logger.warning(f"{name} exited with code {p.returncode} at step {status.get('step')}; "
                                        f"see {out / (name + '.log')}")
            step = status.get("step", -1)
            if progress and step != shown and (tty or step % 50 == 0 or status.get("done")):
                shown = step
                line = (f"step {step:4d}  coverage {status.get('coverage', 0):.3f}  messages {counts['messages']}  "
                        f"{time.monotonic() - start:5.1f} s")
                sys.stderr.write(f"\r{line} " if tty else line + "\n")
                sys.stderr.flush()
        node.spin(timeout_s=0.3)  # the final status
    finally:
        _stop_all(procs, grace=0 if interrupted else 10.0)
        if recorder is not None:
            recorder.close()
        node.close()
    if progress:
        sys.stderr.write("\n")
    if interrupted:
        raise LaunchError("interrupted; every process was stopped")
    if procs["sim"].returncode != 0:
        raise LaunchError(f"the simulator exited with code {procs['sim'].returncode}; see {out / 'sim.log'}")
    metrics = json.loads((out / "metrics.json").read_text())
    agents_out = [json.loads((out / f"agent_{k}.json").read_text()) for k in range(n)
                  if (out / f"agent_{k}.json").exists()]
    metrics["exchanges"] = {key: sum(a["exchanges"].get(key, 0) for a in agents_out)
                            for key in ("sent", "received", "lost", "out_of_range", "timeouts")}
    metrics["launch"] = {"died": died, "drop_rate": drop_rate, "wall_s": round(time.monotonic() - start, 2),
                         "domain": domain,
                         "agent_exit_codes": {k: p.returncode for k, p in procs.items() if k != "sim"},
                         "recorded_messages": recorder.count if recorder is not None else 0}
    write_picture(out / "final.png", metrics)
    return metrics


def _stop_all(procs: dict[str, subprocess.Popen], grace: float) -> None:
    end = time.monotonic() + grace
    for p in procs.values():
        while p.poll() is None and time.monotonic() < end:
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


def write_picture(path: Path, metrics: dict) -> None:
    """Team map with every trajectory, then each agent's own global map with its trajectory."""
    globals_ = np.array(metrics["global_maps"], dtype=np.int8)
    save_png(path, run_panels(np.array(metrics["truth"], dtype=np.int8), np.minimum.reduce(list(globals_)),
                              np.array(metrics["trajectories_yx"]), agent_maps=globals_))
