"""`dmarl launch`: the simulator node and one agent node per robot, each its own OS process, on loopback
(`Loopback`) or each on a network host of its own (`Hosts`).

Every value is checked before anything starts. The nodes are those of the launch file (launch/team.launch.py, built
by `team.team_nodes`) with the same arguments; their parameters are written once to DIR/params.yaml (the world once
under `/**`); agent k runs in namespace /agent_k.
The launcher is itself an rclpy node: it follows /exploration_status for progress and, with --record, writes
every topic to an MCAP file as rosbag2 does. Ctrl-C (or SIGTERM) stops every process cleanly.
The nodes write the results themselves, so a dead launcher loses none: DIR/metrics.json and DIR/final.png (the
simulator: the `dmarl eval` record, maps and trajectories; the launcher adds its own record to the JSON),
DIR/agent_<k>.json (each agent's final global map and exchange counters).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import yaml

from dmarl_msgs_py import ros
from dmarl_msgs_py.exit_codes import ExitCode

from .processes import _netns_of, _spawn, _stop_after_end, _stop_all, installed_executable, where_stuck
from .report import RunOutcome, _host_record, _tail, finish
from .spec import LaunchError, LaunchRequest, LaunchSpec, RunContext
from .team import SIM_NODE, NodeSpec, RunParameters, RunSettings, TeamArguments, nest, run_parameters, team_nodes
from .watcher import Watcher


def launch(request: LaunchRequest) -> dict:
    """Run one deployment to its end and return its metrics (also in OUT/metrics.json). `request.hosts`: every
    node on a network host of its own (`hosts.HostNetwork`), the radio range enforced by the network."""
    spec = LaunchSpec.check(request)
    r, out, n = spec.request, spec.out, spec.num_agents
    # a run of its own: the domain the user chose, else a free one held for this run (two launches never meet);
    # on hosts the run's own network already keeps every other run out
    claim = ros.claim_run_domain() if spec.domain is None and not r.hosts else None
    domain = claim.domain if claim is not None else (spec.domain or 0)
    out.mkdir(parents=True, exist_ok=True)
    params = out / "params.yaml"
    run = run_parameters(spec.world, spec.where, RunSettings(
        r.seed, listeners=int(r.record is not None),  # the recorder must hear every topic from step 0
        action_timeout=r.action_timeout, exchange_timeout=r.exchange_timeout, drop_rate=r.drop_rate,
        sim_out=str(out / "metrics.json"), agent_outs={k: str(out / f"agent_{k}.json") for k in range(n)},
        radio=r.hosts))
    nodes = team_nodes(TeamArguments(policy=str(spec.policy), num_agents=n, map=str(r.map_file or ""),
                                     params_file=str(params)))
    from dmarl_core.fileio import atomic_write

    atomic_write(params, run.as_yaml().encode())
    for stale in ["metrics.json", "final.png", "hosts.json", *(f"agent_{k}.json" for k in range(n))]:
        (out / stale).unlink(missing_ok=True)
    ctx = RunContext(out, n, None if r.record is None else Path(r.record), domain, r.progress, r.drop_rate, params)
    deployment: Deployment = Hosts(run, nodes, ctx, spec.policy, r.overlay) if r.hosts else Loopback(nodes, ctx)
    try:
        return deployment.run()
    finally:
        if claim is not None:
            claim.release()


class Deployment(Protocol):
    """Where the nodes of a run go and how it is followed: `run` starts them, follows the run to its end, stops
    them and returns the metrics."""

    def run(self) -> dict: ...


@dataclass
class Loopback:
    """Every node a process of this machine, on the run's own domain, discovery on loopback only."""

    nodes: list[NodeSpec]
    ctx: RunContext

    def run(self) -> dict:
        env = ros.loopback_environment(domain=self.ctx.domain)
        saved = dict(os.environ)
        os.environ.update(env)  # the launcher's own node
        try:
            return _run(loopback_plan(self.nodes, self.ctx.out, env), self.ctx)
        finally:
            os.environ.clear()
            os.environ.update(saved)


@dataclass
class Hosts:
    """Every node on a network host of its own (`hosts.HostNetwork`: a network namespace per robot and one for the
    simulator, on a bridge of the run's own), DDS over the hosts' WireGuard overlay (`overlay.Overlay`), the radio
    range enforced by nftables rules."""

    parameters: RunParameters
    nodes: list[NodeSpec]
    ctx: RunContext
    policy: Path  # each robot gets its own copy of the model
    overlay: bool = True  # False: DDS on the bare bridge (the benchmark's comparison only)

    def run(self) -> dict:
        return _launch_on_hosts(self.parameters, self.nodes, self.ctx, self.policy, self.overlay)


def _launch_on_hosts(run: RunParameters, nodes: list[NodeSpec], ctx: RunContext, policy: Path,
                     overlay: bool = True) -> dict:
    """Build the hosts, run the launcher's own node (progress, radio, recorder) as a station process on the
    simulator's host, and remove every namespace at the end, whatever happened. This process does no DDS: a
    participant remembers the interfaces of the namespace where its process first used DDS."""
    from . import hosts as hostnet
    from . import overlay as wireguard

    out = ctx.out
    network, plan, env = _host_plan(run, nodes, out, policy, ctx.domain, overlay)
    station = out / "hosts" / hostnet.SIM / "station.json"
    result = station.with_name("station_result.json")
    result.unlink(missing_ok=True)
    stopper = ros.Stopper().install()
    try:
        # the plan without the environments (they hold the user's); the station builds each from its own
        profiles = {k: e["FASTRTPS_DEFAULT_PROFILES_FILE"] for k, (_c, _log, _cwd, e) in plan.items()}
        station.write_text(json.dumps({"plan": {k: [c, str(log), str(cwd), profiles[k]]
                                                for k, (c, log, cwd, _e) in plan.items()},
                                       "out": str(out), "num_agents": ctx.num_agents, "run_id": network.run_id,
                                       "record": str(ctx.record) if ctx.record is not None else None,
                                       "domain": ctx.domain, "progress": ctx.progress, "drop_rate": ctx.drop_rate,
                                       "params": str(ctx.params), "overlay": overlay}))
        before = hostnet.machine_counters()
        child = subprocess.Popen([*network.exec_prefix(hostnet.SIM), sys.executable, "-m", "dmarl_bringup.launch",
                                  str(station)], env=env)
        while child.poll() is None:
            if stopper.stopping:
                child.send_signal(signal.SIGINT)
                child.wait()
            time.sleep(0.1)
        after = hostnet.machine_counters()
    finally:
        stopper.restore()
        network.remove()
        wireguard.remove_run(network.run_id)  # its keys and sockets, once every wireguard-go is gone
    if result.is_file():
        outcome = json.loads(result.read_text())
    elif stopper.stopping:  # stopped before the station could say anything: the hosts, with every node, are gone
        outcome = {"error": "interrupted; every process was stopped"}
    else:
        outcome = {"error": f"the launcher's station process exited with code {child.returncode} and said nothing"}
    if outcome.get("error"):
        raise LaunchError(outcome["error"])
    metrics = json.loads((out / "metrics.json").read_text())
    metrics["hosts"]["machine_interfaces"] = {k: after[k] - before[k] for k in after}
    from dmarl_core.fileio import atomic_write_json

    atomic_write_json(out / "metrics.json", metrics)
    return metrics


def station_main(station: Path) -> int:
    """The launcher's own node on the simulator's host (`_launch_on_hosts`): run the plan written there."""
    from . import hosts as hostnet

    spec = json.loads(Path(station).read_text())
    plan = {k: (c, Path(log), Path(cwd), {**ros.hosts_environment(spec["domain"]),
                                          "FASTRTPS_DEFAULT_PROFILES_FILE": profile})
            for k, (c, log, cwd, profile) in spec["plan"].items()}
    network = hostnet.HostNetwork(spec["num_agents"], run_id=spec["run_id"])
    result = Path(station).with_name("station_result.json")
    try:
        ctx = RunContext(Path(spec["out"]), spec["num_agents"], Path(spec["record"]) if spec["record"] else None,
                         spec["domain"], spec["progress"], spec["drop_rate"], Path(spec["params"]))
        _run(plan, ctx, network, overlay=spec["overlay"])
    except LaunchError as exc:
        result.write_text(json.dumps({"error": str(exc)}))
        return 1
    result.write_text(json.dumps({"error": None}))
    return 0


def loopback_plan(nodes: list[NodeSpec], out: Path, env: dict) -> dict[str, tuple]:
    """{process: (command, log, working folder, environment)} of a deployment on this machine: each node's
    installed executable with the arguments the launch file gives it (`NodeSpec.ros_args`)."""
    plan = {}
    for spec in nodes:
        process = "sim" if spec.full_name == SIM_NODE else f"agent_{spec.overrides['agent_id']}"
        executable = installed_executable(spec.package, spec.executable)
        plan[process] = ([str(executable), *spec.ros_args()], out / f"{process}.log", None, env)
    return plan


def _host_plan(run: RunParameters, nodes: list[NodeSpec], out: Path, policy: Path, domain: int, overlay: bool):
    """The network of a run on hosts, and each host's process as `ros2 run` starts it: the installed executable
    with `--ros-args --params-file` of the host's own params.yaml (every parameter of its node), in the host's own
    folder OUT/hosts/<host>/ (a robot's holds its copy of the model, its log and its result). Removes what a
    SIGKILLed run left first. With `overlay`, each host's DDS profile puts every packet on the overlay."""

    from dmarl_agent.model_folder import copy_verified_model

    from . import hosts as hostnet
    from . import overlay as wireguard

    hostnet.check_tools()
    if overlay:
        wireguard.check_tools()
    wireguard.remove_stale(report=lambda line: print(f"dmarl launch: {line}", file=sys.stderr))
    network = hostnet.HostNetwork(len(nodes) - 1).create()
    try:
        cells = int(run.shared["grid_size"]) ** 2
        tunnels = wireguard.Overlay(network, cells).create() if overlay else None
        plan = {}
        for spec in nodes:
            is_sim = spec.full_name == SIM_NODE
            k = -1 if is_sim else int(spec.overrides["agent_id"])
            role = hostnet.SIM if is_sim else hostnet.robot_role(k)
            process = "sim" if is_sim else f"agent_{k}"
            folder = out / "hosts" / role
            folder.mkdir(parents=True, exist_ok=True)
            own = run.of_node(spec)
            if is_sim:
                own["out"] = str(folder / "metrics.json")
                for stale in ("metrics.json", "final.png"):
                    (folder / stale).unlink(missing_ok=True)
            else:
                shutil.rmtree(folder / "model", ignore_errors=True)
                copy_verified_model(policy, folder / "model")  # the robot's own copy: the verified files only
                own["policy"] = str(folder / "model")
                own["out"] = str(folder / f"agent_{k}.json")
                (folder / f"agent_{k}.json").unlink(missing_ok=True)
            (folder / "params.yaml").write_text(yaml.safe_dump({spec.full_name: {"ros__parameters": nest(own)}},
                                                               sort_keys=False))
            exe = installed_executable(spec.package, spec.executable)
            command = [*network.exec_prefix(role), str(exe), "--ros-args", "--params-file", str(folder / "params.yaml")]
            if not is_sim:
                command += ["-r", f"__ns:={spec.namespace}"]
            if tunnels is not None:  # a host shares no file
                (folder / "fastdds.xml").write_text(tunnels.profile(role, ros.FASTDDS_PROFILE_FILE.read_text()))
            else:
                shutil.copyfile(ros.FASTDDS_PROFILE_FILE, folder / "fastdds.xml")
            env = {**ros.hosts_environment(domain), "FASTRTPS_DEFAULT_PROFILES_FILE": str(folder / "fastdds.xml")}
            plan[process] = (command, folder / f"{process}.log", folder, env)
        from dmarl_core.fileio import atomic_write_json

        atomic_write_json(out / "hosts.json", {**network.describe(),
                                               **({"overlay": tunnels.describe()} if tunnels is not None else {})})
    except BaseException:
        network.remove()
        wireguard.remove_run(network.run_id)
        raise
    return network, plan, plan["sim"][3]


def _gather(out: Path, network, n: int) -> None:
    """Each host's results and log, copied from its folder into OUT (the layout of a run on this machine)."""

    from . import hosts as hostnet

    folders = {"sim": out / "hosts" / hostnet.SIM, **{f"agent_{k}": out / "hosts" / hostnet.robot_role(k)
                                                      for k in range(n)}}
    for process, folder in folders.items():
        names = ["metrics.json", "final.png", "sim.log"] if process == "sim" else [f"{process}.json", f"{process}.log"]
        for name in names:
            if (folder / name).is_file():
                shutil.copyfile(folder / name, out / name)


def _run(plan: dict, ctx: RunContext, network=None, overlay: bool = False) -> dict:
    """Start the processes of `plan`, follow the run to its end, stop them, and return the metrics (the run's
    report, `report.finish`)."""
    stopper = ros.Stopper().install()
    context = ros.init(["dmarl_launch"], ctx.domain)
    watcher = Watcher(context, ctx.num_agents, ctx.record)
    outcome = RunOutcome(start=time.monotonic())
    radio = channel = tunnels = None
    if network is not None:
        from . import hosts as hostnet
        from . import overlay as wireguard

        tunnels = wireguard.Overlay(network) if overlay else None  # read here: the launcher built it
        radio = hostnet.Radio(network, tunnels.addresses(h.role for h in network.robots()) if tunnels else None)
        channel = hostnet.RadioChannel(radio, ctx.num_agents)  # the simulator's alone: an inherited socket
        watcher.follow_actions(ctx.num_agents)
    try:
        for name, (command, log, cwd, env) in plan.items():
            if name == "sim" and channel is not None:
                fd = channel.sim_end.fileno()
                outcome.procs[name] = _spawn([*command, "-p", f"radio_fd:={fd}"], log, env, cwd, pass_fds=(fd,))
                channel.start()
            else:
                outcome.procs[name] = _spawn(command, log, env, cwd)
        _follow(plan, ctx, watcher, stopper, outcome, hosts=network is not None)
        if network is None and outcome.procs["sim"].poll() == ExitCode.STARTUP_TIMEOUT:
            # before they are stopped: what each agent still running was doing (the report names the silent ones)
            outcome.stuck = {name: where_stuck(p, plan[name][1]) for name, p in outcome.procs.items()
                             if name != "sim" and p.poll() is None}
        if outcome.failed_start:
            _stop_all(outcome.procs, grace=0)
            raise LaunchError(outcome.failed_start + "; every process was stopped")
        ros.spin_until(watcher.executor, None, 0.3)  # the final status
        if network is not None and watcher.status.get("done") and not stopper.stopping:
            outcome.stopped_after_end = _stop_after_end(watcher, outcome.procs)
    finally:
        gone = [f"agent_{k}" for k in watcher.status.get("absent", [])] if watcher.status.get("done") else []
        # absent at the end: none waited
        _stop_all(outcome.procs, grace=0 if stopper.stopping else 10.0, not_waited=gone)
        watcher.close()
        import rclpy

        rclpy.shutdown(context=context)
        stopper.restore()
        if channel is not None:
            channel.close()
        outcome.host_record = _host_record(network, radio, tunnels) if network is not None else None
        if radio is not None:
            radio.close()
        if network is not None:
            _gather(ctx.out, network, ctx.num_agents)
    if ctx.progress:
        sys.stderr.write("\n")
    outcome.interrupted = stopper.stopping
    outcome.status, outcome.recorded, outcome.recording_cut = watcher.status, watcher.recorded, watcher.recording_cut
    outcome.recording_refused = watcher.recording_refused
    return finish(plan, ctx, outcome)


def _follow(plan: dict, ctx: RunContext, watcher: Watcher, stopper: ros.Stopper, outcome: RunOutcome,
            hosts: bool) -> None:
    """Follow the run until the simulator exits or a signal comes: name the agents that die, note where each
    process runs (on hosts), show the progress."""
    shown, tty = -1, sys.stderr.isatty()
    procs = outcome.procs
    while procs["sim"].poll() is None and not stopper.stopping:
        watcher.executor.spin_once(timeout_sec=0.1)
        status = watcher.status
        for name, p in procs.items():
            if name != "sim" and p.poll() not in (None, 0) and name not in outcome.died and not status.get("done"):
                outcome.died[name] = p.returncode
                watcher.get_logger().warning(f"{name} exited with code {p.returncode} at step "
                                             f"{status.get('step')}: {_tail(plan[name][1])}")
                if p.returncode == ExitCode.BAD_INPUT:  # exit 2 comes before anything ran (the exit-code table)
                    # refused its parameters or files at start: the run cannot be what was asked for
                    outcome.failed_start = f"{name} refused to start (exit code 2): {_tail(plan[name][1], 2)}"
                    return
        step = status.get("step", -1)
        if hosts and not outcome.process_netns and step >= 0:  # every node runs by now: where is each
            outcome.process_netns = {name: _netns_of(p.pid) for name, p in procs.items()}
        if ctx.progress and step != shown and (tty or step % 50 == 0 or status.get("done")):
            shown = step
            recorded = f"  recorded {watcher.recorded}" if ctx.record is not None else ""
            line = (f"step {step:4d}  coverage {float(status.get('coverage', 0)):.3f}{recorded}  "
                    f"{time.monotonic() - outcome.start:5.1f} s")
            sys.stderr.write(f"\r{line} " if tty else line + "\n")
            sys.stderr.flush()


if __name__ == "__main__":
    sys.exit(station_main(Path(sys.argv[1])))
