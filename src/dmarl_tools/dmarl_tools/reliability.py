"""`dmarl reliability`: the lossy-radio degradation curve of the deployed system, and docs/reliability.md.

For each drop rate the shipped policy is launched (simulator + one process per agent) on the first test maps;
each map received in an exchange is lost with that probability. The page lists every fault and bad input we
tried, what happens, and the test that shows it.
"""

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from dmarl_agent.launch import launch
from dmarl_msgs_py.fileio import atomic_write, atomic_write_json

FAULTS = [
    ("agent process killed (SIGKILL) mid-run", "the simulator waits `--action-timeout`, then that agent stays each "
     "step without further waiting; the run finishes; `metrics.json: deployed.absent_steps` says which agent and "
     "which steps", "tests/test_faults.py::test_agent_killed_then_restarted"),
    ("agent restarted mid-run", "it handshakes, joins at the current step, rebuilds its global map from its local map "
     "(everything it sensed) and later exchanges; the simulator logs that it is back",
     "tests/test_faults.py::test_agent_killed_then_restarted"),
    ("simulator killed", "every agent exits within 5 s with 'no message from the simulator … it is gone' and exit "
     "code 4, after writing its final map; the launcher reports the simulator's exit code and keeps the files written",
     "tests/test_faults.py::test_simulator_killed_every_agent_exits_within_5_s"),
    ("lossy radio (drop rate on map exchange)", "runs finish; lost maps are counted (`exchanges.lost`); the "
     "curve below", "`dmarl reliability` (this page)"),
    ("short data, width × height mismatch, values outside -1..100, NaN pose, bad resolution", "rejected before any "
     "handler, counted per (topic, kind), logged once per kind; the node keeps running",
     "tests/test_dds_runtime.py::test_malformed_samples_are_rejected_counted_and_the_node_keeps_running"),
    ("random bytes and random messages on every topic an agent subscribes to, another agent's id, stale or future "
     "steps", "no exception escapes a handler; the agent's maps stay 50 × 50 with values 0/1/2",
     "tests/test_fuzz.py (hypothesis)"),
    ("truncated or non-CDR bytes", "Cyclone drops malformed CDR before Python; our decoder raises DecodeError for "
     "what it cannot parse", "tests/test_msgs_wire.py::test_truncated_and_foreign_bytes_are_decode_errors"),
    ("a map from an agent out of range", "never merged; counted as `exchanges.out_of_range`",
     "tests/test_deployment.py::test_a_map_from_an_agent_out_of_range_never_enters"),
    ("checkpoint with wrong shapes, agent count, reward case, layout, grid size; truncated, corrupt or missing file",
     "CheckpointError naming the file and the field; weights load with safetensors only, never unpickled",
     "tests/test_train.py (checkpoint tests)"),
    ("training killed", "`--resume` continues from the newest complete checkpoint (LATEST is replaced only after a "
     "checkpoint folder is complete) and ends with the same weights as an uninterrupted run",
     "tests/test_train.py::test_same_seed_same_weights_and_resume_ends_where_an_uninterrupted_run_ends"),
    ("results, maps, recordings written while killed", "JSON, PNG, maps and checkpoints are written to a temporary "
     "file and renamed; an MCAP recording is renamed from `.part` when closed",
     "tests/test_maps_and_bad_input.py::test_writes_are_atomic_and_keep_the_old_file_on_failure"),
    ("invalid command-line values and configs", "a message that names the value; exit code 2",
     "tests/test_maps_and_bad_input.py::test_cli_reports_bad_values_and_exits_nonzero and config tests"),
]


def degradation(policy: Path, rates: list[float], maps: int, horizon: int = 1000) -> list[dict]:
    rows = []
    base_domain = 120 + os.getpid() % 40
    for i, rate in enumerate(rates):
        steps, lost, received, ok = [], 0, 0, 0
        for m in range(maps):
            with tempfile.TemporaryDirectory() as tmp:
                metrics = launch(policy, Path(tmp), test_map=m, domain=base_domain + i, horizon=horizon,
                                 progress=False, drop_rate=rate)
            pm = metrics["per_map"][0]
            steps.append(pm["n_steps"] if pm["success"] else horizon)
            ok += pm["success"]
            lost += metrics["exchanges"]["lost"]
            received += metrics["exchanges"]["received"]
        rows.append({"drop_rate": rate, "maps": maps, "n_steps_mean": float(np.mean(steps)),
                     "n_steps_std": float(np.std(steps, ddof=1)) if maps > 1 else 0.0, "per_map": steps,
                     "robustness": ok / maps, "maps_lost": lost, "maps_received": received})
    return rows


def make_reliability(policy: Path, rates: list[float], maps: int, docs: Path = Path("docs")) -> Path:
    start = time.perf_counter()
    rows = degradation(policy, rates, maps)
    atomic_write_json(docs / "reliability_curve.json", {"policy": str(policy), "rows": rows})
    lines = ["# Reliability: faults and bad input", "",
             "| fault or bad input | what happens | shown by |", "| --- | --- | --- |"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in FAULTS]
    lines += ["", "## Lossy radio: steps to 90 % against the drop rate", "",
              f"`.venv/bin/dmarl reliability --policy {policy} --maps {maps} --rates "
              f"{','.join(str(r) for r in rates)}` (deployed: simulator + 4 agent processes per run; test maps "
              f"0–{maps - 1}; failures count 1000; took {time.perf_counter() - start:.0f} s):", "",
              "| drop rate | n_steps mean | std | robustness | maps lost | maps received |",
              "| --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['drop_rate']:.0%} | {r['n_steps_mean']:.1f} | {r['n_steps_std']:.1f} | "
                     f"{r['robustness']:.2f} | {r['maps_lost']} | {r['maps_received']} |")
    out = docs / "reliability.md"
    atomic_write(out, ("\n".join(lines) + "\n").encode())
    return out
