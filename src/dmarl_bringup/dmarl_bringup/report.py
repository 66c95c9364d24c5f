"""The run's report: what disturbed it, what the hosts' network did, which processes were unreachable, which
result files were lost, the tail of a process's log; `finish` writes it."""

from __future__ import annotations

import json
import re
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dmarl_core.fileio import atomic_write_json
from dmarl_msgs_py.exit_codes import ExitCode

from .processes import STACK_HEADER
from .spec import LaunchError, RunContext


def _host_record(network, radio, overlay=None) -> dict:
    """What the network did: every host, what each bridge port carried, the overlay (each host's address and
    public key, what the guards dropped, by source) and the radio: packets dropped out of range, how long each
    change of the links took (the launcher adds what the machine's own interfaces saw)."""
    applied = radio.apply_s if radio is not None else []
    return {**network.describe(), "ports": network.port_counters(),
            **({"overlay": overlay.describe(), "dropped": overlay.dropped()} if overlay is not None else {}),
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
    two different messages for one role and step (an action, an observation, a map), maps from robots out of radio
    range (on hosts), actions that came late or not at all, a run-time parameter someone changed, partners' maps
    that did not come in time, agents absent for a while, a second publisher on an action topic, a process that
    died before the end, a peer host whose traffic went over its rate limit or that sent fragments of samples
    larger than any node sends (on hosts).
    A disturbed run is reported as such (`dmarl launch` exits 6), never as a clean one."""
    deployed = metrics["deployed"]
    found: dict[str, Any] = {
        "simulator_rejected": deployed["rejected"],
        "agents_rejected": {str(k): a["rejected"] for k, a in sorted(agents.items()) if a.get("rejected")},
        "conflicting_actions": deployed.get("conflicting_actions", {}),
        "agents_conflicting": {str(k): a["conflicting"] for k, a in sorted(agents.items()) if a.get("conflicting")},
        # on hosts the network carries no map between robots out of radio range, so one that came was sent by
        # someone the radio rules do not know (on one machine every agent hears every map and drops those)
        "out_of_range_maps": {str(k): a["exchanges"]["out_of_range"] for k, a in sorted(agents.items())
                              if "hosts" in metrics and a.get("exchanges", {}).get("out_of_range")},
        "agents_forged_skips": {str(k): a["forged_skips"] for k, a in sorted(agents.items()) if a.get("forged_skips")},
        "missing_actions": len(deployed["missing_actions"]),
        "exchange_timeouts": metrics.get("exchanges", {}).get("timeouts", 0),
        "absent_steps": deployed["absent_steps"],
        "stale_actions": deployed["stale_actions"],
        "crowded_action_topics": deployed["crowded_action_topics"],
        "died": metrics["launch"]["died"],
        "unreachable_hosts": metrics.get("hosts", {}).get("unreachable", {}),
        "rate_limited_peers": metrics.get("hosts", {}).get("dropped", {}).get("rate_limited", {}),
        "oversized_from_peers": metrics.get("hosts", {}).get("dropped", {}).get("oversized", {}),
        "parameter_changes": {name: changes for name, changes in
                              [("sim", deployed.get("parameter_changes", [])),
                               *((f"agent_{k}", a.get("parameter_changes", [])) for k, a in sorted(agents.items()))]
                              if changes},
    }
    return {kind: value for kind, value in found.items() if value}


def _tail(log: Path, lines: int = 3) -> str:
    """The last `lines` lines of a process's log, leaving out the stacks it wrote when asked where it was
    (`processes.where_stuck`; the report says that apart)."""
    try:
        text = log.read_text(errors="replace").strip().splitlines()
    except OSError:
        return f"see {log}"
    kept, in_dump = [], False
    for line in text:
        in_dump = bool(STACK_HEADER.match(line)) or (in_dump and line.startswith("  File "))
        if not in_dump and line.strip():
            kept.append(line)
    return " | ".join(kept[-lines:]) + f" (see {log})"


def _named_agents(plan: dict, died: dict[str, int], stuck: dict[str, str] | None = None) -> str:
    """What the agents the simulator's last lines name (`agents [k, ...] never started` / `did not report ready`)
    were doing when it gave up: exited on their own with a code (`died`, as the launcher saw them) or still
    running (with what `stuck` says it was doing, `processes.where_stuck`), and the end of each one's own log.
    '' where none is named."""
    try:
        lines = plan["sim"][1].read_text(errors="replace").strip().splitlines()[-3:]
    except OSError:
        return ""
    named = sorted({int(k) for line in lines for group in re.findall(r"agents \[([\d, ]+)\]", line)
                    for k in group.split(",")})
    parts = []
    for name in (f"agent_{k}" for k in named):
        if name in plan:
            state = f"had exited with code {died[name]}" if name in died else "was still running"
            if name not in died and stuck and name in stuck:
                state += f" ({stuck[name]})"
            parts.append(f"{name} {state}: {_tail(plan[name][1], 2)}")
    return "".join(f"; {part}" for part in parts)


@dataclass
class RunOutcome:
    """What the launcher saw of a run, for its report."""

    start: float  # time.monotonic() when the processes were started
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)
    died: dict[str, int] = field(default_factory=dict)  # agents that exited before the end, with their codes
    process_netns: dict[str, str] = field(default_factory=dict)  # on hosts: the network namespace of each process
    stopped_after_end: list[str] = field(default_factory=list)  # on hosts: agents stopped once the run had ended
    host_record: dict | None = None  # on hosts: what the network and the radio did
    interrupted: bool = False  # a signal stopped the run
    status: dict = field(default_factory=dict)  # the simulator's last /exploration_status
    recorded: int = 0  # messages written to the bag
    recording_cut: str = ""  # why the recording stopped early ("" if it did not)
    failed_start: str = ""  # an agent that refused its parameters or files at start, and why
    recording_refused: dict[str, int] = field(default_factory=dict)  # {topic: oversized messages not recorded}
    stuck: dict[str, str] = field(default_factory=dict)  # agents still running when the simulator gave up at start


def finish(plan: dict, ctx: RunContext, outcome: RunOutcome) -> dict:
    """The run's metrics: the simulator's metrics.json with the exchanges, the launch record and what disturbed
    the run added (and written back), or LaunchError naming what failed or what was lost."""
    out, n, procs = ctx.out, ctx.num_agents, outcome.procs
    if outcome.interrupted:
        kept = out / "metrics.json"
        at = json.loads(kept.read_text()).get("interrupted", {}).get("at_step") if kept.exists() else None
        raise LaunchError("interrupted; every process was stopped" + (
            f"; the run up to step {at} is in {kept} and final.png" if at is not None else ""))
    if procs["sim"].returncode == ExitCode.RESULT_NOT_WRITTEN:
        raise LaunchError(_results_lost(out, n, procs, outcome.status))
    if procs["sim"].returncode != 0:
        raise LaunchError(f"the simulator exited with code {procs['sim'].returncode}: {_tail(plan['sim'][1])}"
                          + _named_agents(plan, outcome.died, outcome.stuck))
    metrics = json.loads((out / "metrics.json").read_text())
    agents_out = [json.loads((out / f"agent_{k}.json").read_text()) for k in range(n)
                  if (out / f"agent_{k}.json").exists()]
    metrics["exchanges"] = {key: sum(a["exchanges"].get(key, 0) for a in agents_out)
                            for key in ("sent", "received", "lost", "out_of_range", "timeouts")}
    hosts = outcome.host_record is not None
    metrics["launch"] = {"died": outcome.died, "drop_rate": ctx.drop_rate,
                         "wall_s": round(time.monotonic() - outcome.start, 2), "domain": ctx.domain,
                         "params": str(ctx.params),
                         "agent_exit_codes": {k: p.returncode for k, p in procs.items() if k != "sim"},
                         "recorded_messages": outcome.recorded,
                         **({"stopped_after_end": outcome.stopped_after_end} if hosts else {})}
    if outcome.host_record is not None:
        metrics["hosts"] = {**outcome.host_record, "process_netns": outcome.process_netns,
                            "unreachable": _unreachable(metrics, procs)}
    metrics["disturbed"] = disturbances(metrics, {a["agent"]: a for a in agents_out})
    if outcome.recording_cut:
        metrics["launch"]["recording_cut"] = outcome.recording_cut
    if outcome.recording_refused:  # no node of the run sends such a message: someone else wrote it
        metrics["launch"]["recording_refused"] = outcome.recording_refused
        metrics["disturbed"]["oversized_messages"] = outcome.recording_refused
    try:
        atomic_write_json(out / "metrics.json", metrics)  # with the exchanges and the launch record
    except OSError as exc:
        raise LaunchError(f"could not add the launch record to {out / 'metrics.json'} ({exc.strerror or exc}): the "
                          "simulator's metrics.json is kept; lost: the exchange counts, the exit codes and what "
                          f"disturbed the run ({sorted(metrics['disturbed']) or 'nothing'})") from None
    if any(c == ExitCode.RESULT_NOT_WRITTEN for c in metrics["launch"]["agent_exit_codes"].values()):
        raise LaunchError(_results_lost(out, n, procs, outcome.status))
    failed = {k: c for k, c in metrics["launch"]["agent_exit_codes"].items()
              if c != ExitCode.OK and not (k in outcome.stopped_after_end and c == ExitCode.INTERRUPTED)}
    missing = [f"agent_{k}.json" for k in range(n) if not (out / f"agent_{k}.json").exists()]
    unreachable = metrics.get("hosts", {}).get("unreachable", {})  # named there; their files are gathered too
    failed = {k: c for k, c in failed.items() if k.removeprefix("agent_") not in unreachable}
    if failed or missing:
        raise LaunchError(f"the run finished but agents failed (exit codes {failed}, missing {missing}); "
                          f"metrics are in {out / 'metrics.json'}")
    return metrics
