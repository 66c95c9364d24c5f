"""The run's report: what disturbed it, what the hosts' network did, which processes were unreachable, which
result files were lost, the tail of a process's log."""


from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any

from dmarl_msgs_py.exit_codes import ExitCode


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
