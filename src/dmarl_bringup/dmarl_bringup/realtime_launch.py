"""`dmarl launch --realtime`: the real-time world (`dmarl_realtime`) and one agent node per robot on the goal
interface, each its own OS process on loopback, the nodes and parameters of the launch file with `interface:=goal
world:=realtime`. Every value is checked before anything starts.

Faults, at simulated times: `kill` SIGKILLs a robot's agent (its robot stops where its last goal takes it, the
others go on), `rejoin` starts it again (it reads the latched map and goes on), maps that come late
(`map_latency`) and a radio that loses relayed maps (`drop_rate`) are the world's.
OUT/metrics.json: the world's record (seconds_to_target, distance, goals, exchanges, the real-time factor) with
the launch's (faults applied, exit codes, each agent's decision times) added; OUT/final.png; OUT/agent_<k>.json.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import yaml

from dmarl_core.fileio import atomic_write, atomic_write_json, check_writable
from dmarl_msgs_py import ros, topics
from dmarl_msgs_py.exit_codes import ExitCode

from .processes import _spawn, _stop_all, installed_executable
from .report import _tail
from .spec import LaunchError, check_new_bag
from .team import REALTIME_NODE, NodeSpec, TeamArguments, nest, team_nodes
from .watcher import Watcher


@dataclass(frozen=True)
class Fault:
    """Robot `robot`'s agent process killed (SIGKILL) or started again, at `at` simulated seconds."""

    kind: Literal["kill", "rejoin"]
    robot: int
    at: float

    @classmethod
    def parse(cls, kind: Literal["kill", "rejoin"], text: str) -> Fault:
        """ROBOT@SECONDS, e.g. 0@30."""
        robot, sep, at = text.partition("@")
        try:
            fault = cls(kind, int(robot), float(at))
        except ValueError:
            raise LaunchError(f"--{kind} {text!r}: write ROBOT@SECONDS, e.g. 0@30") from None
        if not sep or fault.robot < 0 or not fault.at > 0:
            raise LaunchError(f"--{kind} {text!r}: a robot index >= 0 and a simulated time > 0, e.g. 0@30")
        return fault


@dataclass(frozen=True)
class RealtimeRequest:
    """What `dmarl launch --realtime` was asked for."""

    policy: str  # a frontier model's name or folder, or a goal rule (nearest-frontier / frontier, minpos-gain)
    out: Path
    agents: int = 3
    map_file: Path | None = None  # a map_server YAML; None: a generated SLAM-style map of `map_seed`
    map_seed: int = 1
    seed: int = 0  # the start cells, the policies' and the radio's randomness
    speed_up: float = 4.0  # simulated seconds per wall second
    speed: float = 0.5
    sense_range: float = 3.0
    comm_range: float | None = None  # None: the model's r_c
    horizon: float = 1800.0  # simulated seconds
    target: float = 0.9
    drop_rate: float = 0.0
    map_latency: float = 0.0
    faults: tuple[Fault, ...] = ()
    share_in_range: bool = False  # a model's agents also share whenever a teammate is in range
    record: Path | None = None
    domain: int | None = None
    progress: bool = True


def check(r: RealtimeRequest) -> tuple[str, Path, float, float]:
    """(the agents' policy parameter, the map file, r_c, the model's cell size), every value checked; a generated
    map is written to OUT."""
    from dmarl_agent.goal_explorer import RULE_MODEL, goal_rule_of
    from dmarl_agent.model_folder import resolve_model, verify_model

    for name, value in (("--speed-up", r.speed_up), ("--speed", r.speed), ("--sense-range", r.sense_range),
                        ("--horizon", r.horizon), ("--target", r.target)):
        if not value > 0:
            raise LaunchError(f"{name} must be > 0, got {value}")
    if r.target > 1:
        raise LaunchError(f"--target must be in (0, 1], got {r.target}")
    if not 0 <= r.drop_rate < 1:
        raise LaunchError(f"--drop-rate must be in [0, 1), got {r.drop_rate}")
    if r.map_latency < 0:
        raise LaunchError(f"--map-latency must be >= 0, got {r.map_latency}")
    if r.agents < 1:
        raise LaunchError(f"--agents must be >= 1, got {r.agents}")
    killed: set[int] = set()
    for f in sorted(r.faults, key=lambda f: f.at):
        if f.robot >= r.agents:
            raise LaunchError(f"--{f.kind} {f.robot}@{f.at:g}: there are robots 0..{r.agents - 1}")
        if f.kind == "rejoin" and f.robot not in killed:
            raise LaunchError(f"--rejoin {f.robot}@{f.at:g}: robot {f.robot} is not killed before then (--kill)")
        if f.kind == "kill" and f.robot in killed:
            raise LaunchError(f"--kill {f.robot}@{f.at:g}: robot {f.robot} is already killed then")
        (killed.add if f.kind == "kill" else killed.discard)(f.robot)
    out = Path(r.out)
    if out.exists() and not out.is_dir():
        raise LaunchError(f"--out {out} is a file; name a folder")
    if r.record is not None:
        check_new_bag(Path(r.record))
    try:
        check_writable(out / "metrics.json", "--out")
        if r.record is not None:
            check_writable(Path(r.record) / "metadata.yaml", "--record")
    except OSError as exc:
        raise LaunchError(str(exc)) from None
    rule = goal_rule_of(r.policy)
    model = resolve_model(RULE_MODEL if rule else r.policy).resolve()
    meta = verify_model(model)
    if meta.get("action_space") != "frontier":
        raise LaunchError(f"--policy {r.policy}: it chooses primitive moves (one cell a step), which only the "
                          "lockstep simulator carries out; the real-time world's robots take goals from a frontier "
                          "model (e.g. case5_mates) or a goal rule (frontier, minpos-gain)")
    comm_range = r.comm_range if r.comm_range is not None else float(meta["env"]["comm_range"])
    if not comm_range > 0:
        raise LaunchError(f"--comm-range must be > 0, got {comm_range}")
    if r.map_file is not None:
        map_file = Path(r.map_file).resolve()
    else:
        import numpy as np

        from dmarl_core.maps import write_map_yaml
        from dmarl_sim.slam_maps import slam_style_map

        out.mkdir(parents=True, exist_ok=True)
        map_file = write_map_yaml(out / f"slam_{r.map_seed}.yaml", slam_style_map(np.random.default_rng(r.map_seed)),
                                  0.05).resolve()
    from dmarl_core.maps import MapFileError
    from dmarl_sim.realtime import starts_for

    cell_size = float(meta["env"]["cell_size"])
    try:
        starts_for(map_file, r.agents, cell_size, comm_range, r.seed)
    except MapFileError as exc:
        raise LaunchError(f"--map {exc}") from None
    except ValueError as exc:
        raise LaunchError(f"--map {map_file}: {exc}") from None
    return (rule or str(model)), map_file, comm_range, cell_size


def realtime_parameters(r: RealtimeRequest, map_file: Path, comm_range: float, cell_size: float,
                        out: Path) -> dict:
    """The run's params file: use_sim_time for every node, the world's settings, each agent's result file."""
    world = {"map": str(map_file), "num_agents": r.agents, "cell_size": cell_size, "seed": r.seed,
             "speed": r.speed, "sense_range": r.sense_range, "comm_range": comm_range, "target": r.target,
             "horizon": r.horizon, "speed_up": r.speed_up, "map_latency": r.map_latency,
             "drop_rate": r.drop_rate, "out": str(out / "metrics.json")}
    doc = {"/**": {"ros__parameters": {"use_sim_time": True}},
           REALTIME_NODE: {"ros__parameters": nest(world)}}
    for k in range(r.agents):
        doc[f"{topics.robot_ns(k)}/agent"] = {"ros__parameters": {
            "seed": r.seed, "share_in_range": r.share_in_range, "out": str(out / f"agent_{k}.json")}}
    return doc


def launch_realtime(r: RealtimeRequest) -> dict:
    """Run the real-time world with its agents to the end and return the metrics (also in OUT/metrics.json)."""
    policy, map_file, comm_range, cell_size = check(r)
    out = Path(r.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    params = out / "params.yaml"
    atomic_write(params, yaml.safe_dump(realtime_parameters(r, map_file, comm_range, cell_size, out),
                                        sort_keys=False).encode())
    for stale in ["metrics.json", "final.png", *(f"agent_{k}.json" for k in range(r.agents))]:
        (out / stale).unlink(missing_ok=True)
    nodes = team_nodes(TeamArguments(policy=policy, num_agents=r.agents, map=str(map_file), params_file=str(params),
                                     interface="goal", world="realtime"))
    claim = ros.claim_run_domain() if r.domain is None and not os.environ.get("ROS_DOMAIN_ID") else None
    domain = claim.domain if claim is not None else ros.domain_id(r.domain)
    env = ros.loopback_environment(domain=domain)
    saved = dict(os.environ)
    os.environ.update(env)  # the launcher's own node
    try:
        return _run(r, nodes, out, env, domain, params)
    finally:
        os.environ.clear()
        os.environ.update(saved)
        if claim is not None:
            claim.release()


def _command(spec: NodeSpec) -> list[str]:
    return [str(installed_executable(spec.package, spec.executable)), *spec.ros_args()]


def _run(r: RealtimeRequest, nodes: list[NodeSpec], out: Path, env: dict, domain: int, params: Path) -> dict:
    import rclpy

    stopper = ros.Stopper().install()
    context = ros.init(["dmarl_launch"], domain)
    from dmarl_core.maps import read_map_file

    pixels = read_map_file(Path(nodes[0].overrides["map"]))[0].size  # the largest message: a robot's map
    watcher = Watcher(context, r.agents, None if r.record is None else Path(r.record),
                      recorded=topics.realtime_topics(r.agents), max_message_bytes=pixels + (64 << 10))
    commands = {("sim" if spec.full_name == REALTIME_NODE else f"agent_{spec.overrides['agent_id']}"): _command(spec)
                for spec in nodes}
    procs: dict[str, subprocess.Popen] = {}
    retired: list[subprocess.Popen] = []  # agents' processes killed by a fault
    applied: list[dict] = []
    died: dict[str, int] = {}
    pending = sorted(r.faults, key=lambda f: f.at)
    start = time.monotonic()
    shown = -1.0
    try:
        for name, command in commands.items():
            procs[name] = _spawn(command, out / f"{name}.log", env)
        while procs["sim"].poll() is None and not stopper.stopping:
            watcher.executor.spin_once(timeout_sec=0.1)
            t = float(watcher.status.get("t", 0.0))
            while pending and t >= pending[0].at:
                fault = pending.pop(0)
                name = f"agent_{fault.robot}"
                if fault.kind == "kill":
                    procs[name].send_signal(signal.SIGKILL)
                    procs[name].wait()
                    retired.append(procs.pop(name))
                else:  # its log goes on in the same file
                    log = open(out / f"{name}.log", "ab")
                    log.write(f"--- rejoined at {t:.1f} simulated s ---\n".encode())
                    log.flush()
                    procs[name] = subprocess.Popen(commands[name], stdout=log, stderr=subprocess.STDOUT,
                                                   start_new_session=True, env=env)
                applied.append({"kind": fault.kind, "robot": fault.robot, "asked_s": fault.at, "at_s": round(t, 1)})
                watcher.get_logger().info(f"{fault.kind} robot {fault.robot} at {t:.1f} simulated s")
            for name, p in procs.items():
                if name != "sim" and p.poll() not in (None, 0) and name not in died:
                    died[name] = p.returncode
                    watcher.get_logger().warning(f"{name} exited with code {p.returncode}: "
                                                 f"{_tail(out / f'{name}.log')}")
            if r.progress and t >= shown + 30:
                shown = t
                print(f"t {t:6.1f} s  coverage {float(watcher.status.get('coverage', 0)):.3f}  "
                      f"{time.monotonic() - start:5.1f} s", file=sys.stderr)
        ros.spin_until(watcher.executor, None, 0.3)
    finally:
        _stop_all(procs, grace=0 if stopper.stopping else 10.0,
                  not_waited=[n for n in procs if n != "sim"])  # the agents run until stopped
        watcher.close()
        rclpy.shutdown(context=context)
        stopper.restore()
    if stopper.stopping:
        raise LaunchError("interrupted; every process was stopped")
    code = procs["sim"].returncode
    if code != ExitCode.OK:
        raise LaunchError(f"the real-time world exited with code {code}: {_tail(out / 'sim.log')}")
    metrics = json.loads((out / "metrics.json").read_text())
    agents = {}
    for k in range(r.agents):
        path = out / f"agent_{k}.json"
        if path.exists():
            a = json.loads(path.read_text())
            agents[str(k)] = {"goals": len(a["goals"]), "state": a["state"], "decision_seconds": a["decision_seconds"],
                              "rejected": a["rejected"]}
    metrics["launch"] = {"wall_s": round(time.monotonic() - start, 2), "domain": domain, "params": str(params),
                         "faults": applied, "died": died, "recorded_messages": watcher.recorded,
                         "share_in_range": r.share_in_range,
                         "agent_exit_codes": {k: p.returncode for k, p in procs.items() if k != "sim"}}
    metrics["agent_nodes"] = agents
    if watcher.recording_refused:
        metrics["launch"]["recording_refused"] = watcher.recording_refused
    if watcher.recording_cut:
        metrics["launch"]["recording_cut"] = watcher.recording_cut
    metrics["disturbed"] = {kind: v for kind, v in (("died", died), ("world_rejected", metrics["rejected"]),
                                                    ("oversized_messages", watcher.recording_refused)) if v}
    atomic_write_json(out / "metrics.json", metrics)
    missing = [f"agent_{k}.json" for k in range(r.agents) if str(k) not in agents
               and not any(f.robot == k and f.kind == "kill" for f in r.faults)]
    if missing:
        raise LaunchError(f"the run finished but agents wrote no results ({missing}); see the logs in {out}")
    return metrics
