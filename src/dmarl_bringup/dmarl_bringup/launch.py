"""`dmarl launch`: the simulator node and one agent node per robot, each its own OS process, on loopback.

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
from functools import partial
from pathlib import Path
from typing import Any

import yaml

from dmarl_core.config import EVAL_HORIZON, EnvConfig
from dmarl_core.fileio import check_writable
from dmarl_msgs_py import qos, ros, timing, topics
from dmarl_msgs_py.exit_codes import ExitCode
from dmarl_msgs_py.validate import parse_status

from .team import SIM_NODE, NodeSpec, RunParameters, TeamArguments, nest, run_parameters, team_nodes


class LaunchError(RuntimeError):
    """A launch that could not run or finish; the message says which process and why."""


def _spawn(command: list[str], log_path: Path, env: dict, cwd: Path | None = None) -> subprocess.Popen:
    log = open(log_path, "wb")
    return subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=env, cwd=cwd)


def installed_executable(package: str) -> Path:
    """The console script `ros2 run PACKAGE PACKAGE` starts: lib/PACKAGE/PACKAGE of the sourced colcon install
    that holds the package (the ament index), else of this interpreter's prefix, else the one pip put beside it."""
    candidates = []
    try:
        from ament_index_python.packages import get_package_prefix

        candidates.append(Path(get_package_prefix(package)) / "lib" / package / package)
    except (ImportError, LookupError, ValueError, OSError):
        pass  # not in a sourced install (no AMENT_PREFIX_PATH, or the package is not in it)
    candidates += [Path(sys.prefix) / "lib" / package / package, Path(sys.executable).with_name(package)]
    for candidate in candidates:
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return candidate
    raise LaunchError(f"no installed executable {package} (looked at {', '.join(map(str, candidates))}): run "
                      "scripts/setup.sh or `colcon build`")


def check_launch_values(policy: Path, out: Path, agents: int | None, test_map: int, map_file: Path | None,
                        map_seed: int | None, record: Path | None, domain: int | None, horizon: int, seed: int,
                        drop_rate: float) -> tuple[dict, int | None]:
    """Every value of a launch, checked before anything starts; (checkpoint config, the domain id the user chose
    with --domain or ROS_DOMAIN_ID, else None)."""
    from dmarl_sim.testmaps import TESTSET_SIZE

    if not 0.0 <= drop_rate < 1.0:
        raise LaunchError(f"--drop-rate must be in [0, 1), got {drop_rate}")
    if seed < 0 or (map_seed is not None and map_seed < 0):
        raise LaunchError(f"--seed and --map-seed must be >= 0, got {seed}, {map_seed}")
    if horizon < 1:
        raise LaunchError(f"--horizon must be >= 1, got {horizon}")
    if map_file is None and map_seed is None and not 0 <= test_map < TESTSET_SIZE:
        raise LaunchError(f"--test-map must be in 0..{TESTSET_SIZE - 1}, got {test_map}")
    if map_file is not None and not map_file.is_file():
        raise LaunchError(f"--map {map_file}: not a file")
    if out.exists() and not out.is_dir():
        raise LaunchError(f"--out {out} is a file; name a folder")
    if record is not None and (record.suffix == ".mcap" or record.is_file()):
        raise LaunchError(f"--record {record}: name a bag folder (as `ros2 bag record -o` does), not a file")
    if record is not None and record.is_dir() and any(record.iterdir()):
        raise LaunchError(f"--record {record}: the folder exists and is not empty; name a new bag")
    try:  # a place that cannot be written is named now, not after the run
        check_writable(out / "metrics.json", "--out")
        if record is not None:
            check_writable(record / "metadata.yaml", "--record")
    except OSError as exc:
        raise LaunchError(str(exc)) from None
    try:
        domain_id = ros.domain_id(domain) if domain is not None or os.environ.get("ROS_DOMAIN_ID") else None
    except ValueError as exc:
        raise LaunchError(str(exc)) from None
    from dmarl_agent.model_folder import verify_model  # no torch: the launcher starts its nodes 2 s sooner

    meta = verify_model(policy)  # every weights file whole (raises CheckpointError naming the problem)
    n = meta["num_agents"]
    if meta.get("action_space") == "frontier":  # one shared actor: any team size
        if agents is not None:
            meta = {**meta, "num_agents": agents, "env": {**meta["env"], "num_agents": agents}}
    elif agents is not None and agents != n:
        raise LaunchError(f"--agents {agents}: the checkpoint {policy} has actors for {n} agents "
                          "(a frontier-selection model runs any team size)")
    check_world(meta, test_map, map_file, map_seed, seed)
    return meta, domain_id


def check_world(meta: dict, test_map: int, map_file: Path | None, map_seed: int | None, seed: int) -> None:
    """The world the simulator will build, built here first (the same function), so that a map that does not
    load, or that has no room for the team, is named before any process starts, with the launcher's flags."""
    from dmarl_core.config import EnvConfig
    from dmarl_core.maps import MapFileError
    from dmarl_sim.sim_node import choose_world

    cfg = EnvConfig.from_dict(meta["env"])
    try:
        choose_world(cfg, test_map, str(map_file or ""), -1 if map_seed is None else map_seed, seed,
                     report=lambda line: print(line, file=sys.stderr))
    except MapFileError as exc:
        raise LaunchError(f"--map {exc}") from None
    except ValueError as exc:
        message = str(exc).replace("num_agents=", "--agents ").replace("use map_seed or map", "use --map-seed or --map")
        raise LaunchError(message) from None


def launch(policy: Path, out: Path, agents: int | None = None, test_map: int = 0, map_file: Path | None = None,
           map_seed: int | None = None, record: Path | None = None, domain: int | None = None,
           horizon: int = EVAL_HORIZON, seed: int = 0, progress: bool = True,
           action_timeout: float = timing.ACTION_TIMEOUT_S, drop_rate: float = 0.0,
           exchange_timeout: float = timing.EXCHANGE_TIMEOUT_S, hosts: bool = False) -> dict:
    """Run one deployment to its end and return its metrics (also in OUT/metrics.json). `hosts`: every node on a
    network host of its own (`hosts.HostNetwork`), the radio range enforced by the network."""
    from dmarl_agent.model_folder import resolve_model

    policy, out = resolve_model(policy).resolve(), Path(out).resolve()  # paths a node started anywhere can use
    meta, domain = check_launch_values(policy, out, agents, test_map, map_file, map_seed, record, domain, horizon,
                                       seed, drop_rate)
    n = meta["num_agents"]
    # a run of its own: the domain the user chose, else a free one held for this run (two launches never meet);
    # on hosts the run's own network already keeps every other run out
    claim = ros.claim_run_domain() if domain is None and not hosts else None
    domain = claim.domain if claim is not None else (domain or 0)
    out.mkdir(parents=True, exist_ok=True)
    params = out / "params.yaml"
    where = {} if map_file is not None else {"map_seed": map_seed} if map_seed is not None else {"test_map": test_map}
    run = run_parameters(EnvConfig.from_dict(meta["env"]).replace(horizon=horizon), where, seed,
                         listeners=int(record is not None),  # the recorder must hear every topic from step 0
                         action_timeout=action_timeout, exchange_timeout=exchange_timeout, drop_rate=drop_rate,
                         sim_out=str(out / "metrics.json"),
                         agent_outs={k: str(out / f"agent_{k}.json") for k in range(n)}, radio=hosts)
    nodes = team_nodes(TeamArguments(policy=str(policy), num_agents=n, map=str(map_file or ""),
                                     params_file=str(params)))
    from dmarl_core.fileio import atomic_write

    atomic_write(params, run.as_yaml().encode())
    for stale in ["metrics.json", "final.png", "hosts.json", *(f"agent_{k}.json" for k in range(n))]:
        (out / stale).unlink(missing_ok=True)
    if hosts:
        return _launch_on_hosts(run, nodes, out, policy, domain, n, record, progress, drop_rate, params)
    env = ros.loopback_environment(domain=domain)
    saved = dict(os.environ)
    os.environ.update(env)  # the launcher's own node
    try:
        return _run(loopback_plan(nodes, out, env), out, n, record, domain, progress, None, drop_rate, params)
    finally:
        os.environ.clear()
        os.environ.update(saved)
        if claim is not None:
            claim.release()


def _launch_on_hosts(run: RunParameters, nodes: list[NodeSpec], out: Path, policy: Path, domain: int, n: int,
                     record: Path | None, progress: bool, drop_rate: float, params: Path) -> dict:
    """Build the hosts, run the launcher's own node (progress, radio, recorder) as a station process on the
    simulator's host, and remove every namespace at the end, whatever happened. This process does no DDS: a
    participant remembers the interfaces of the namespace where its process first used DDS."""
    from . import hosts as hostnet

    network, plan, env = _host_plan(run, nodes, out, policy, domain)
    station = out / "hosts" / hostnet.SIM / "station.json"
    result = station.with_name("station_result.json")
    result.unlink(missing_ok=True)
    stopper = ros.Stopper().install()
    try:
        # the plan without the environments (they hold the user's); the station builds each from its own
        profiles = {k: e["FASTRTPS_DEFAULT_PROFILES_FILE"] for k, (_c, _log, _cwd, e) in plan.items()}
        station.write_text(json.dumps({"plan": {k: [c, str(log), str(cwd), profiles[k]]
                                                for k, (c, log, cwd, _e) in plan.items()},
                                       "out": str(out), "num_agents": n, "run_id": network.run_id,
                                       "record": str(record) if record is not None else None, "domain": domain,
                                       "progress": progress, "drop_rate": drop_rate, "params": str(params)}))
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
        _run(plan, Path(spec["out"]), spec["num_agents"], Path(spec["record"]) if spec["record"] else None,
             spec["domain"], spec["progress"], network, spec["drop_rate"], Path(spec["params"]))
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
        plan[process] = ([str(installed_executable(spec.package)), *spec.ros_args()], out / f"{process}.log", None,
                         env)
    return plan


def _host_plan(run: RunParameters, nodes: list[NodeSpec], out: Path, policy: Path, domain: int):
    """The network of a run on hosts, and each host's process as `ros2 run` starts it: the installed executable
    with `--ros-args --params-file` of the host's own params.yaml (every parameter of its node), in the host's own
    folder OUT/hosts/<host>/ (a robot's holds its copy of the model, its log and its result). Removes what a
    SIGKILLed run left first."""

    from . import hosts as hostnet

    hostnet.check_tools()
    hostnet.remove_stale(report=lambda line: print(f"dmarl launch: {line}", file=sys.stderr))
    network = hostnet.HostNetwork(len(nodes) - 1).create()
    try:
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
                shutil.copytree(policy, folder / "model", dirs_exist_ok=True)  # the robot's own copy
                own["policy"] = str(folder / "model")
                own["out"] = str(folder / f"agent_{k}.json")
                (folder / f"agent_{k}.json").unlink(missing_ok=True)
            (folder / "params.yaml").write_text(yaml.safe_dump({spec.full_name: {"ros__parameters": nest(own)}},
                                                               sort_keys=False))
            exe = installed_executable(spec.package)
            command = [*network.exec_prefix(role), str(exe), "--ros-args", "--params-file", str(folder / "params.yaml")]
            if not is_sim:
                command += ["-r", f"__ns:={spec.namespace}"]
            shutil.copyfile(ros.FASTDDS_PROFILE_FILE, folder / "fastdds.xml")  # a host shares no file
            env = {**ros.hosts_environment(domain), "FASTRTPS_DEFAULT_PROFILES_FILE": str(folder / "fastdds.xml")}
            plan[process] = (command, folder / f"{process}.log", folder, env)
        from dmarl_core.fileio import atomic_write_json

        atomic_write_json(out / "hosts.json", network.describe())
    except BaseException:
        network.remove()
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


def _run(plan: dict, out: Path, n: int, record: Path | None, domain: int, progress: bool, network,
         drop_rate: float, params: Path) -> dict:
    """Start the processes of `plan`, follow the run to its end, stop them, and return the metrics."""
    stopper = ros.Stopper().install()
    context = ros.init(["dmarl_launch"], domain)
    watcher = Watcher(context, n, record)
    radio = None
    if network is not None:
        from . import hosts as hostnet

        radio = hostnet.Radio(network)
        watcher.follow_radio(radio, n)
        watcher.follow_actions(n)
    procs = {}
    stopped_after_end: list[str] = []
    process_netns: dict[str, str] = {}
    died: dict[str, int] = {}
    start = time.monotonic()
    shown = -1
    tty = sys.stderr.isatty()
    try:
        for name, (command, log, cwd, env) in plan.items():
            procs[name] = _spawn(command, log, env, cwd)
        while procs["sim"].poll() is None and not stopper.stopping:
            watcher.executor.spin_once(timeout_sec=0.1)
            status = watcher.status
            for name, p in procs.items():
                if name != "sim" and p.poll() not in (None, 0) and name not in died and not status.get("done"):
                    died[name] = p.returncode
                    watcher.get_logger().warning(f"{name} exited with code {p.returncode} at step "
                                                 f"{status.get('step')}: {_tail(plan[name][1])}")
            step = status.get("step", -1)
            if network is not None and not process_netns and step >= 0:  # every node runs by now: where is each
                process_netns = {name: _netns_of(p.pid) for name, p in procs.items()}
            if progress and step != shown and (tty or step % 50 == 0 or status.get("done")):
                shown = step
                recorded = f"  recorded {watcher.recorded}" if record is not None else ""
                line = (f"step {step:4d}  coverage {float(status.get('coverage', 0)):.3f}{recorded}  "
                        f"{time.monotonic() - start:5.1f} s")
                sys.stderr.write(f"\r{line} " if tty else line + "\n")
                sys.stderr.flush()
        ros.spin_until(watcher.executor, None, 0.3)  # the final status
        if network is not None and watcher.status.get("done") and not stopper.stopping:
            stopped_after_end = _stop_after_end(watcher, procs)
    finally:
        gone = [f"agent_{k}" for k in watcher.status.get("absent", [])] if watcher.status.get("done") else []
        _stop_all(procs, grace=0 if stopper.stopping else 10.0, not_waited=gone)  # absent at the end: none waited
        watcher.close()
        import rclpy

        rclpy.shutdown(context=context)
        stopper.restore()
        host_record = _host_record(network, radio) if network is not None else None
        if radio is not None:
            radio.close()
        if network is not None:
            _gather(out, network, n)
    if progress:
        sys.stderr.write("\n")
    if stopper.stopping:
        kept = out / "metrics.json"
        at = json.loads(kept.read_text()).get("interrupted", {}).get("at_step") if kept.exists() else None
        raise LaunchError("interrupted; every process was stopped" + (
            f"; the run up to step {at} is in {kept} and final.png" if at is not None else ""))
    if procs["sim"].returncode == ExitCode.RESULT_NOT_WRITTEN:
        raise LaunchError(_results_lost(out, n, procs, watcher.status))
    if procs["sim"].returncode != 0:
        raise LaunchError(f"the simulator exited with code {procs['sim'].returncode}: {_tail(plan['sim'][1])}")
    metrics = json.loads((out / "metrics.json").read_text())
    agents_out = [json.loads((out / f"agent_{k}.json").read_text()) for k in range(n)
                  if (out / f"agent_{k}.json").exists()]
    metrics["exchanges"] = {key: sum(a["exchanges"].get(key, 0) for a in agents_out)
                            for key in ("sent", "received", "lost", "out_of_range", "timeouts")}
    metrics["launch"] = {"died": died, "drop_rate": drop_rate, "wall_s": round(time.monotonic() - start, 2),
                         "domain": domain, "params": str(params),
                         "agent_exit_codes": {k: p.returncode for k, p in procs.items() if k != "sim"},
                         "recorded_messages": watcher.recorded,
                         **({"stopped_after_end": stopped_after_end} if network is not None else {})}
    if host_record is not None:
        metrics["hosts"] = {**host_record, "process_netns": process_netns,
                            "unreachable": _unreachable(metrics, procs)}
    metrics["disturbed"] = disturbances(metrics, {a["agent"]: a for a in agents_out})
    if watcher.recording_cut:
        metrics["launch"]["recording_cut"] = watcher.recording_cut
    from dmarl_core.fileio import atomic_write_json

    try:
        atomic_write_json(out / "metrics.json", metrics)  # with the exchanges and the launch record
    except OSError as exc:
        raise LaunchError(f"could not add the launch record to {out / 'metrics.json'} ({exc.strerror or exc}): the "
                          "simulator's metrics.json is kept; lost: the exchange counts, the exit codes and what "
                          f"disturbed the run ({sorted(metrics['disturbed']) or 'nothing'})") from None
    if any(c == ExitCode.RESULT_NOT_WRITTEN for c in metrics["launch"]["agent_exit_codes"].values()):
        raise LaunchError(_results_lost(out, n, procs, watcher.status))
    failed = {k: c for k, c in metrics["launch"]["agent_exit_codes"].items()
              if c != ExitCode.OK and not (k in stopped_after_end and c == ExitCode.INTERRUPTED)}
    missing = [f"agent_{k}.json" for k in range(n) if not (out / f"agent_{k}.json").exists()]
    unreachable = metrics.get("hosts", {}).get("unreachable", {})  # named there; their files are gathered too
    failed = {k: c for k, c in failed.items() if k.removeprefix("agent_") not in unreachable}
    if failed or missing:
        raise LaunchError(f"the run finished but agents failed (exit codes {failed}, missing {missing}); "
                          f"metrics are in {out / 'metrics.json'}")
    return metrics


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


def _netns_of(pid: int) -> str:
    try:
        return os.readlink(f"/proc/{pid}/ns/net")
    except OSError:
        return "gone"


def _host_record(network, radio) -> dict:
    """What the network did: every host, what each bridge port carried, and the radio: packets dropped out of
    range, how long each change of the links took (the launcher adds what the machine's own interfaces saw)."""
    applied = radio.apply_s if radio is not None else []
    return {**network.describe(), "ports": network.port_counters(),
            "radio_dropped_packets": radio.dropped() if radio is not None else {},
            "radio_apply_ms": {"changes": len(applied),
                               "mean": round(1e3 * sum(applied) / len(applied), 2) if applied else None,
                               "max": round(1e3 * max(applied), 2) if applied else None}}


def _unreachable(metrics: dict, procs: dict) -> dict[str, str]:
    """{agent: why} for each robot whose host was still unreachable at the end: absent to the last step."""
    last = metrics["per_map"][0]["n_steps"] - 1
    out = {}
    for k, runs in metrics["deployed"]["absent_steps"].items():
        if runs and runs[-1][1] >= last:
            code = procs[f"agent_{k}"].returncode
            out[k] = (f"agent {k}'s host did not answer from step {runs[-1][0]} to the end (its process exited "
                      f"with code {code})")
    return out


def _results_lost(out: Path, n: int, procs: dict[str, subprocess.Popen], status: dict) -> str:
    """What a run whose result files could not all be written (a full disk) kept and lost, with the outcome from
    the simulator's final status, which no disk could take away."""
    wanted = ["metrics.json", "final.png", *(f"agent_{k}.json" for k in range(n))]
    lost = [name for name in wanted if not (out / name).exists()]
    kept = sorted(p.name for p in out.iterdir() if p.is_file() and not p.name.startswith("."))
    writers = [name for name, p in procs.items() if p.returncode == ExitCode.RESULT_NOT_WRITTEN]
    shown = {**status, "coverage": round(float(status.get("coverage", 0.0)), 3)}
    outcome = ", ".join(f"{key} {shown[key]}" for key in ("step", "coverage", "success") if key in status)
    return (f"the run finished ({outcome or 'no final status'}) but {', '.join(writers)} could not write "
            f"{'its' if len(writers) == 1 else 'their'} results in {out} (see the logs; a full disk?): lost "
            f"{', '.join(lost) or 'nothing else'}; kept {', '.join(kept) or 'nothing'}")


def disturbances(metrics: dict, agents: dict[int, dict]) -> dict[str, Any]:
    """What disturbed a finished run, by kind ({} for a clean run): messages the simulator or an agent rejected,
    two different messages for one role and step (an action, an observation), actions that came late or not at
    all, partners' maps that did not come in time, agents absent for a while, a second publisher on an action
    topic, a process that died before the end.
    A disturbed run is reported as such (`dmarl launch` exits 3), never as a clean one."""
    deployed = metrics["deployed"]
    found: dict[str, Any] = {
        "simulator_rejected": deployed["rejected"],
        "agents_rejected": {str(k): a["rejected"] for k, a in sorted(agents.items()) if a.get("rejected")},
        "conflicting_actions": deployed.get("conflicting_actions", {}),
        "agents_conflicting": {str(k): a["conflicting"] for k, a in sorted(agents.items()) if a.get("conflicting")},
        "missing_actions": len(deployed["missing_actions"]),
        "exchange_timeouts": metrics.get("exchanges", {}).get("timeouts", 0),
        "absent_steps": deployed["absent_steps"],
        "stale_actions": deployed["stale_actions"],
        "crowded_action_topics": deployed["crowded_action_topics"],
        "died": metrics["launch"]["died"],
        "unreachable_hosts": metrics.get("hosts", {}).get("unreachable", {}),
    }
    return {kind: value for kind, value in found.items() if value}


def _tail(log: Path, lines: int = 3) -> str:
    try:
        text = log.read_text(errors="replace").strip().splitlines()
    except OSError:
        return f"see {log}"
    return " | ".join(text[-lines:]) + f" (see {log})"


class Watcher:
    """The launcher's node: /exploration_status for progress and, with a recording, every topic of the run."""

    def __init__(self, context, num_agents: int, record: Path | None):
        from rclpy.node import Node
        from std_msgs.msg import String

        self.node = Node("dmarl_launch", context=context)
        self.status: dict = {}
        self.recorded = 0
        self.acted: dict[str, int] = {}
        self.recorder = None
        self.node.create_subscription(String, topics.STATUS, self._on_status, qos.MAP)
        if record is not None:
            from dmarl_bringup.record import BagRecorder

            self.recorder = BagRecorder(record)
            # every topic of the run, from the one table, and every node's log lines
            for name, topic in [*topics.run_topics(num_agents), (topics.ROSOUT.name, topics.ROSOUT)]:
                depth = topic.qos if topic.qos in (qos.MAP, qos.ROSOUT) else qos.RECORD
                self.node.create_subscription(topic.msg_type, name, partial(self._record, name), depth, raw=True)
                own = [i for i in self.node.get_subscriptions_info_by_topic(name) if i.node_name == "dmarl_launch"]
                self.recorder.add_channel(name, topic.ros_type, topic.qos, str(own[0].topic_type_hash) if own else "")
        self.executor = ros.executor_for(self.node)

    def get_logger(self):
        return self.node.get_logger()

    def follow_actions(self, num_agents: int) -> None:
        """The newest step each agent acted on (`acted`), from its action topic."""
        action = topics.AGENT_TOPICS["action"]

        def on_action(name: str, msg) -> None:
            try:
                step = topics.parse_action(msg)[0]
            except ValueError:
                return
            self.acted[name] = max(self.acted.get(name, -1), step)

        for k in range(num_agents):
            self.node.create_subscription(action.msg_type, action.full_name(k), partial(on_action, f"agent_{k}"),
                                          action.qos)

    def follow_radio(self, radio, num_agents: int) -> None:
        """Put the simulator's links in force on the network as they come (`hosts.Radio`), and say so."""
        links, applied = topics.RADIO_TOPICS[topics.RADIO_LINKS], topics.RADIO_TOPICS[topics.RADIO_APPLIED]
        publisher = self.node.create_publisher(applied.msg_type, applied.name, applied.qos)

        def on_links(msg) -> None:
            try:
                step, pairs = topics.parse_links(msg, num_agents)
            except ValueError as exc:
                self.get_logger().warning(f"ignored on {links.name}: {exc}")
                return
            radio.apply(pairs)
            publisher.publish(topics.step_msg(step))

        self.node.create_subscription(links.msg_type, links.name, on_links, links.qos)

    def _on_status(self, msg) -> None:
        status = parse_status(msg.data)
        if isinstance(status.get("step"), int):
            self.status = status

    @property
    def recording_cut(self) -> str:
        """Why the recording stopped before the end ('' if it did not)."""
        return self.recorder.cut if self.recorder is not None else ""

    def _record(self, topic: str, data: bytes) -> None:
        if self.recorder is not None and self.recorder.write(topic, data, time.time_ns()):
            self.recorded += 1

    def close(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
            if self.recorder.cut:
                self.get_logger().error(self.recorder.cut)
        self.node.destroy_node()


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


if __name__ == "__main__":
    sys.exit(station_main(Path(sys.argv[1])))
