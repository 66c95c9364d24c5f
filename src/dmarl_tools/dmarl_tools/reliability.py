"""`dmarl reliability`: the lossy-radio degradation curve of the deployed system, and docs/reliability.md.

For each drop rate the shipped policy is launched (simulator + one process per agent) on the first test maps;
each map received in an exchange is lost with that probability. The page lists every fault and bad input we
tried, what happens, and the test that shows it.
"""

import tempfile
import time
from pathlib import Path

from dmarl_bringup.launch import LaunchRequest, launch
from dmarl_core.config import EVAL_HORIZON
from dmarl_core.fileio import atomic_write, atomic_write_json
from dmarl_sim.metrics import summarize

FAULTS = [  # (fault or attack, behaviour, what is kept, shown by)
    ("agent process killed (SIGKILL) mid-run", "waited for once (`action_timeout`), then absent: it stays and is not "
     "waited for, so the team keeps its speed; peers do not wait on it in exchanges",
     "the run; `metrics.json: deployed.absent_steps`, `steps_per_s_with_absent`",
     "tests/test_faults.py::test_agent_killed_then_restarted"),
    ("agent restarted mid-run", "handshakes, joins at the current step, rebuilds its map from sensing; the "
     "simulator waits for it again", "the run", "tests/test_faults.py::test_agent_killed_then_restarted"),
    ("agent stopped (SIGSTOP) past its 3 s simulator timeout, then continued",
     "drains what was queued before judging the simulator silent, "
     "skips to the newest step, is waited for again", "the agent and the run",
     "tests/test_faults.py::test_an_agent_stopped_catches_up_and_rejoins"),
    ("simulator killed", "every agent exits on its own (code 4) after 3 s of silence, writing its final map; "
     "the launcher reports the simulator's exit code and its last log lines", "agent_k.json, every log",
     "tests/test_faults.py::test_the_launcher_reports_a_dead_simulator_and_keeps_the_files"),
    ("Ctrl-C / SIGTERM of the launcher (e.g. `timeout`)", "every process is stopped; agents stopped while waiting "
     "write their results, the simulator the run up to the step it was stopped at (`interrupted.at_step`)",
     "metrics.json, final.png, agent_k.json, logs",
     "tests/test_faults.py::test_ctrl_c_on_the_launcher_stops_every_process"),
    ("launcher (and children) SIGKILLed", "nothing half-written under a final name; the nodes write their own "
     "results (a launcher killed alone leaves them running to the end)", "whole JSON/PNG files; the recording's "
     "finished chunks in `BAG/BAG_0.mcap.part`, which `dmarl recording finish` rewrites as a complete bag",
     "tests/test_faults.py::test_a_launch_killed_mid_run_leaves_readable_files"),
    ("malformed but well-typed messages: 0×0, 10×10 or 1×1 maps, a pose at cell 10⁹, steps stamped 10⁶, a status "
     "with `\"step\": 50.0`, from an outsider on the run's own topics and QoS, 50 rounds a second",
     "maps, poses and statuses are taken as serialized bytes and refused by their length and stamp before anything "
     "is converted (3–11 µs each); the rest is checked against the world (/map shape, resolution, origin), the map "
     "bounds and the step window before any state changes; rejected, counted per (topic, kind), logged once; an "
     "extra publisher on an observation topic does not hold the start back; one pass of the step loop takes at most "
     "a queue's depth from each topic, so no flooded topic starves the others; an agent not heard from for 0.5 s "
     "gets its observation again (the flood can push the first copy out of its queue)",
     "the run, step for step (0.84× its speed in `dmarl bench flood`); marked disturbed",
     "tests/test_attacks.py::test_a_malformed_flood_during_a_launch_changes_nothing, "
     "test_malformed_messages_change_no_state_of_an_agent, tests/test_fuzz.py; floods at full rate: below"),
    ("forged `done` status (at the horizon, or with success at every step), again and again during a launch",
     "only a report: an agent ends at its horizon or when the observations stop, never on a status",
     "the run, step for step; every agent exits 0", "tests/test_attacks.py::test_forged_ends_of_the_run_during_a_"
     "launch_change_nothing, test_a_forged_status_is_data_not_an_order"),
    ("a second, different `/map` (origin moved 100 m, another size)", "the world is fixed by the first `/map` that "
     "fits the agent's parameters; a different one is rejected and counted (`world changed`), never adopted",
     "the run", "tests/test_attacks.py::test_a_second_world_is_rejected_and_counted_never_adopted"),
    ("bad node parameters as `ros2 run` passes them: `agent_id:=zero`, `action_timeout:=.nan`, `sim_timeout:=-5.0`, "
     "`grid_size:=100000`", "refused at start (exit 2) with a message naming the parameter; the world's size is "
     "bounded before anything is allocated", "everything",
     "tests/test_colcon_build.py, tests/test_units.py::test_a_world_too_large_for_memory_is_refused_before_anything_"
     "is_allocated"),
    ("hostile model folders: weights linked to /dev/zero or out of the folder, a weights folder elsewhere, a 5 MB "
     "config.json, NaN weights with their sha256 updated; a map YAML that is /dev/zero, a FIFO, a folder or 100 kB",
     "refused with a message naming the file before any unbounded read (regular files inside the folder, sizes "
     "bounded, weights finite)", "everything", "tests/test_train.py::test_hostile_model_folders_are_named_before_"
     "anything_is_read, tests/test_attacks.py::test_hostile_map_files_are_refused_with_a_message"),
    ("a place that cannot be written (`--out` or `--record` under a file, a read-only folder) for launch, eval, "
     "train or a node's `out`; a map YAML with a NaN origin", "named before any work starts", "the run not yet "
     "made", "tests/test_maps_and_bad_input.py::test_a_place_that_cannot_be_written_is_named_before_any_work, "
     "test_a_map_file_with_a_nan_origin_is_named"),
    ("`--out` on a disk that fills up mid-run (with `--record`); a training checkpoint that does not fit",
     "the run goes on and finishes; a node that cannot write its result logs what is lost and exits 5; the "
     "launcher exits 1 naming every file lost and every file kept, with the outcome from the simulator's final "
     "status; the recording stops and keeps its finished chunks; a checkpoint that does not fit names the "
     "iteration lost and the one `--resume` continues from",
     "every file written before; an older file under a final name; `BAG_0.mcap.part`; the last complete checkpoint",
     "tests/test_faults.py::test_a_disk_that_fills_up_mid_run_keeps_what_was_written_and_names_what_was_lost, "
     "test_a_checkpoint_that_does_not_fit_on_the_disk_keeps_the_one_before"),
    ("a well-formed second message for one role and step (another action for agent k, another pose or map for "
     "step t)", "the first is kept; the simulator (`conflicting_actions`) and the agent (`conflicting`) count it; "
     "the run is marked disturbed", "the run's record", "tests/test_attacks.py::test_two_different_messages_for_"
     "one_role_and_step_are_reported_the_first_kept, test_a_second_different_action_for_an_agent_and_step_is_"
     "counted_and_the_first_kept"),
    ("two launches at the same time", "each holds a domain id of its own (ROS 2's `domain_coordinator`) unless "
     "the user picks one; an id a user's launch_testing run holds is skipped",
     "both runs, each equal to its in-process run", "tests/test_attacks.py::test_two_launches_at_once_never_meet, "
     "tests/test_units.py::test_a_domain_held_by_another_ros_tool_is_never_handed_out"),
    ("random messages on every topic an agent subscribes to", "no exception escapes a callback; maps stay 50 × 50 "
     "with values 0/1/2", "the node", "tests/test_fuzz.py (hypothesis)"),
    ("a map from an agent out of range", "never merged; counted as `exchanges.out_of_range`", "Eq. 1",
     "tests/test_deployment.py::test_a_map_from_an_agent_out_of_range_never_enters"),
    ("lossy radio (drop rate on map exchange)", "runs finish; lost maps are counted (`exchanges.lost`)", "the run",
     "`dmarl reliability` (the curve below), tests/test_units.py::test_lossy_radio_drops_the_stated_share_of_"
     "received_maps"),
    ("bad launch values (`--seed -1`, `--map-seed -1`, `--test-map 99`, `--drop-rate 2`, `--domain 300`, "
     "`ROS_DOMAIN_ID=abc`, `--out` a file, `--record` a folder, a checkpoint that does not load)",
     "refused before any process starts, with a message naming the value (exit 1)", "everything",
     "tests/test_attacks.py::test_bad_launch_values_are_named_before_anything_starts, "
     "test_bad_places_and_environment_are_named"),
    ("hostile map files: `image:` /dev/zero, a FIFO, a folder, /etc/passwd; `free_thresh: [1]`, `negate: yes "
     "please`; more than 10⁶ cells", "only a regular file of bounded size is read (relative to the YAML's folder); "
     "a message names the problem and never quotes the file", "everything",
     "tests/test_attacks.py::test_hostile_map_files_are_refused_with_a_message"),
    ("checkpoint with wrong shapes, agent count, reward case, layout, grid size; truncated, corrupt, missing "
     "files; config.json that is a list", "CheckpointError naming the file and the field; safetensors only, "
     "never unpickled", "the model", "tests/test_train.py, tests/test_attacks.py"),
    ("model export killed at any moment", "weights go to a new folder; config.json's atomic rename switches to "
     "it", "a loadable model, old or new", "tests/test_train.py::test_an_export_killed_at_any_moment_leaves_a_"
     "loadable_model"),
    ("`dmarl train` into a folder that holds a model", "refused unless `--resume` or `--overwrite`; a fresh run "
     "clears old training states", "the model", "tests/test_train.py::test_a_folder_that_holds_a_model_is_refused_"
     "unless_resumed_or_overwritten"),
    ("`--resume` with a changed setting (`--case 1` on case 4, `--layout plain`)", "refused, naming the field",
     "the run", "tests/test_train.py::test_resume_refuses_a_changed_setting_and_names_it"),
    ("training killed", "`--resume` continues from the newest complete checkpoint and ends with the same weights",
     "the run", "tests/test_train.py::test_same_seed_same_weights_and_resume_ends_where_an_uninterrupted_run_ends"),
    ("`--threads` beyond the machine's cores", "refused with a message", "everything",
     "tests/test_train.py::test_threads_beyond_the_cores_are_refused"),
]

SECURITY = """## What this stops, and what it does not

The nodes trust nothing they receive: every message is checked against the world and the current step, and
status is data, not an order. A run is isolated from other runs of the project by its own domain id. This stops
accidents (two launches, stale or mistyped publishers, malformed data) and makes a crash by input impossible.
It does **not** authenticate anyone: a process on the same domain that publishes well-formed messages for the
current step on an agent's action topic, or a plausible pose or map, can still steer that agent or the team.
The rclpy of these wheels does not hand the publisher's GID to a callback (its message info has timestamps and
sequence numbers only), so per-message binding of a role to one participant is not available here.

What would stop it is SROS2 (DDS-Security): a certificate per enclave (`/dmarl/sim`, `/dmarl/agent_k`), signed
permissions per topic (only the simulator may publish `/agent_k/local_map`, `/agent_k/pose`, `/clock`,
`/exploration_status`; only agent k may publish `/agent_k/action` and `/agent_k/global_map`), and encryption
of the payload. Measured here: the Fast DDS of the `ros-jazzy-rmw-fastrtps-cpp` wheel is built without the
security plugins (`strings .venv/lib/libfastrtps.so.2.14.5 | grep -c -e PKI-DH -e Access-Permissions` gives 0;
no rmw_cyclonedds wheel exists), so DDS-Security cannot be tested on this machine. The
layout is ready for it: one node per process, one enclave each, and every topic a role publishes is listed in
docs/deployment.md.
"""


FLOOD_BENCH = Path("docs/flood_bench.json")  # `dmarl bench flood --out docs/flood_bench.json`
FLOOD_NAMES = {"malformed_50_rounds_per_s": "malformed, 50 rounds a second",
               "malformed_full_rate": "malformed, full rate",
               "huge_full_rate": "10⁷-cell grids on every `/agent_k/global_map`, full rate"}
FLOOD_TEXT = """The targets of issue 22 (≥ 0.5× the steps/s, ≤ 1.5× the memory, the run step for step under both
full-rate floods) are **not** met, and this is why, from measurements:

- **A flood costs the receiver in DDS before any of our code runs.** One subscriber process with the agent's
  seven subscriptions, not taking anything, spends 0.21 of a core under the full-rate malformed flood (Fast DDS
  receiving and queueing); taking and refusing every message costs another 0.15 (18,500 messages/s; our
  callback is 3–11 µs of it). Each message the outsider publishes reaches one to three agents, so the four
  agents need more CPU than the outsider spends, and on two cores shared with it they cannot keep up.
- **DDS keeps the last samples of a topic from all its writers together** (keep-last counts per instance, and
  these topics have one), so a flood faster than the agent takes pushes the simulator's sample out of the
  queue; the agent then waits for an observation that will not come, the simulator waits `action_timeout` and
  goes on without it. A deeper queue survives a faster flood (at depth 3 the 50-rounds flood already broke the
  run; at 10 it does not), but
- **the queue's depth is also what bounds an agent's memory**: the DDS history holds each sample whole and the
  Fast DDS of these wheels has no per-sample size limit (its `PREALLOCATED` history takes the type's bound, 27
  bytes for these unbounded types, and then refuses every message), so an agent holds up to depth × the
  outsider's sample size per topic: with 10 MB grids, 456 MiB at depth 3, 666–714 MiB at 10 (two runs),
  3.2 GiB at 100 (the same benchmark with `qos.STEP_DATA` at those depths). Depth 10 is the trade-off we
  chose: the moderate flood leaves the run intact, and memory stays bounded by the depth.

What would remove both limits is refusing the outsider's *writer* rather than its messages: DDS-Security access
control (only the simulator may write `/agent_k/local_map`), or content-filtered subscriptions evaluated in C++
before the history. Neither exists in these wheels (no security plugins, see above; this rclpy has no
content-filter options on `create_subscription`)."""


def flood_section(bench: dict) -> list[str]:
    """docs/reliability.md's flood table, from a `dmarl bench flood` result."""
    alone = bench["alone"]
    lines = ["## Floods: what holds, and what only authentication would give", "",
             "`.venv/bin/dmarl bench flood --policy models/case4 --out docs/flood_bench.json` (test map 0, 4 agents; "
             "the run alone, then the same run while `python -m dmarl_tools.flood KIND SECONDS AGENTS RATE` publishes "
             "on the run's own topics with their own QoS, as an informed outsider would; all in one run on this "
             "2-core machine):", "",
             "| flood | outsider's messages/s | steps/s (ratio to alone) | agent peak memory (ratio) | step for step | "
             "actions missing, exchange rounds timed out |", "| --- | --- | --- | --- | --- | --- |",
             f"| none (the run alone) | – | {alone['steps_per_s']} | {alone['agent_rss_mib']:.0f} MiB | – | – |"]
    for key, name in FLOOD_NAMES.items():
        r = bench[key]
        speed = (f"{r['steps_per_s']} ({r['steps_per_s_ratio']})" if r["missing_actions"] < r["steps"]
                 else "– (the simulator ran with the agents absent)")
        lines.append(f"| {name} | {r['flood_messages_per_s']:,} | {speed} | {r['agent_rss_mib']:.0f} MiB "
                     f"({r['agent_rss_ratio']:.2f}) | {'yes' if r['same_run_step_for_step'] else 'no'} | "
                     f"{r['missing_actions']}, {r['exchange_timeouts']} |")
    return lines + ["", FLOOD_TEXT]


def degradation(policy: Path, rates: list[float], maps: int, horizon: int = EVAL_HORIZON) -> list[dict]:
    """Deployed runs on test maps 0..maps-1 at each drop rate; each launch holds a free domain id of its own
    (`ros.claim_run_domain`), so none lands on another run's."""
    rows = []
    for rate in rates:
        per_map, lost, received = [], 0, 0
        for m in range(maps):
            with tempfile.TemporaryDirectory() as tmp:
                metrics = launch(LaunchRequest(policy, Path(tmp), test_map=m, horizon=horizon, progress=False,
                                               drop_rate=rate))
            per_map.append(metrics["per_map"][0])
            lost += metrics["exchanges"]["lost"]
            received += metrics["exchanges"]["received"]
        summary = summarize(per_map, horizon)
        rows.append({"drop_rate": rate, "maps": maps, "n_steps_mean": summary["n_steps"]["mean"],
                     "n_steps_std": summary["n_steps"]["std"], "per_map": summary["n_steps"]["per_map"],
                     "robustness": summary["robustness"], "maps_lost": lost, "maps_received": received})
    return rows


def make_reliability(policy: Path, rates: list[float], maps: int, docs: Path = Path("docs")) -> Path:
    start = time.perf_counter()
    rows = degradation(policy, rates, maps)
    atomic_write_json(docs / "reliability_curve.json", {"policy": str(policy), "rows": rows})
    return write_page(policy, rows, rates, maps, time.perf_counter() - start, docs)


def write_page(policy: Path, rows: list[dict], rates: list[float], maps: int, seconds: float,
               docs: Path = Path("docs")) -> Path:
    """docs/reliability.md from the fault table, the flood benchmark's figures and the degradation curve."""
    import json

    lines = ["# Reliability: faults, attacks and bad input", "",
             "| fault or attack | behaviour | what is kept | shown by |", "| --- | --- | --- | --- |"]
    lines += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in FAULTS]
    lines += ["", SECURITY]
    bench = docs / FLOOD_BENCH.name
    if bench.exists():
        lines += flood_section(json.loads(bench.read_text())) + [""]
    lines += ["", "## Lossy radio: steps to 90 % against the drop rate", "",
              f"`.venv/bin/dmarl reliability --policy {policy} --maps {maps} --rates "
              f"{','.join(str(r) for r in rates)}` (deployed: simulator + 4 agent processes per run; test maps "
              f"0–{maps - 1}; failures count {EVAL_HORIZON}; took {seconds:.0f} s):", "",
              "| drop rate | n_steps mean | std | robustness | maps lost | maps received |",
              "| --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['drop_rate']:.0%} | {r['n_steps_mean']:.1f} | {r['n_steps_std']:.1f} | "
                     f"{r['robustness']:.2f} | {r['maps_lost']} | {r['maps_received']} |")
    out = docs / "reliability.md"
    atomic_write(out, ("\n".join(lines) + "\n").encode())
    return out
