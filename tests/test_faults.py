"""Processes that die: an agent killed and restarted mid-run, the simulator killed."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
from rclpy.node import Node
from ros_domains import fresh_domain
from std_msgs.msg import String

from dmarl_bringup.team import RunSettings, run_parameters
from dmarl_core.config import EnvConfig
from dmarl_msgs_py import qos, ros, topics

pytestmark = pytest.mark.ros  # real DDS processes (or a colcon build): `pytest -m "not ros"` skips them

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "case4"
META = json.loads((MODEL / "config.json").read_text())


def start(module, args, log, domain):
    return subprocess.Popen([sys.executable, "-m", module, "--ros-args", *args], stdout=open(log, "wb"),
                            stderr=subprocess.STDOUT, env=ros.loopback_environment(domain=domain))


def write_params(tmp, horizon, **world):
    cfg = EnvConfig.from_dict(META["env"]).replace(horizon=horizon, **world)
    settings = RunSettings(action_timeout=2.0, sim_out=str(tmp / "metrics.json"),
                           agent_outs={k: str(tmp / f"agent_{k}.json") for k in range(cfg.num_agents)})
    run = run_parameters(cfg, {"test_map": 0}, settings)
    run.shared["policy"] = str(MODEL)  # every agent's (the simulator has no such parameter)
    (tmp / "params.yaml").write_text(run.as_yaml())
    return str(tmp / "params.yaml")


def sim(domain, tmp, horizon, **world):
    return start("dmarl_sim.sim_node", ["--params-file", write_params(tmp, horizon, **world)], tmp / "sim.log", domain)


def agent(k, domain, tmp, log=None):
    return start("dmarl_agent.agent_node", ["--params-file", str(tmp / "params.yaml"), "-r",
                 f"__ns:=/agent_{k}", "-p", f"agent_id:={k}"], log or tmp / f"agent_{k}.log", domain)


# an agent process that has done its slow imports (torch, rclpy, the package) and starts its node when a line
# arrives on stdin: a replacement that joins at a moment of the test's choosing, not after a start-up race
GATED = "import sys; import dmarl_agent.agent_node as node; sys.stdin.readline(); sys.exit(node.main(sys.argv))"


def gated_agent(k, domain, tmp, log):
    return subprocess.Popen([sys.executable, "-c", GATED, "--ros-args", "--params-file", str(tmp / "params.yaml"),
                             "-r", f"__ns:=/agent_{k}", "-p", f"agent_id:={k}"], stdin=subprocess.PIPE,
                            stdout=open(log, "wb"),
                            stderr=subprocess.STDOUT, env=ros.loopback_environment(domain=domain))


def start_system(domain, tmp_path, horizon, **world):
    procs = {"sim": sim(domain, tmp_path, horizon, **world)}
    for k in range(4):
        procs[k] = agent(k, domain, tmp_path)
    return procs, Status(domain)


class Status:
    """An outside observer of /exploration_status."""

    def __init__(self, domain):
        self.context = ros.init(None, domain)
        self.node = Node("watcher", context=self.context)
        self.last = {}
        self.node.create_subscription(String, topics.STATUS, lambda m: self.last.update(json.loads(m.data)), qos.MAP)
        self.executor = ros.executor_for(self.node)

    def wait_step(self, step, timeout=90):
        ros.spin_until(self.executor, lambda: self.last.get("step", -1) >= step or self.last.get("done"), timeout)
        assert self.last.get("step", -1) >= step, f"simulation did not reach step {step}: {self.last}"
        return self.last["step"]

    def wait_absent(self, k, present=False, timeout=90):
        """The step of the first status that says agent k is absent (or, with present, no longer absent)."""
        def seen() -> bool:
            return (k not in self.last.get("absent", [])) if present else (k in self.last.get("absent", []))

        ros.spin_until(self.executor, lambda: seen() or self.last.get("done"), timeout)
        assert seen(), f"agent {k} {'never came back' if present else 'was never absent'}: {self.last}"
        return self.last["step"]

    def close(self):
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def test_agent_killed_then_restarted(tmp_path):
    domain = fresh_domain()
    # the team never finishes (coverage target 1.0), so the run lasts the whole horizon while agent 2 restarts
    procs, status = start_system(domain, tmp_path, 400, coverage_target=1.0)  # it rejoins near step 90
    procs["again"] = gated_agent(2, domain, tmp_path, tmp_path / "agent_2_again.log")
    alive_at = status.wait_step(10)  # agent 2 answered every step before this one
    procs[2].send_signal(signal.SIGKILL)
    procs[2].wait()
    noticed_at = status.wait_absent(2)  # the simulator stopped waiting for it
    status.wait_step(noticed_at + 15)  # the team runs on without it
    procs["again"].stdin.write(b"go\n")  # the replacement starts its node now
    procs["again"].stdin.close()
    back_at = status.wait_absent(2, present=True)
    assert procs["sim"].wait(timeout=180) == 0, (tmp_path / "sim.log").read_text()[-2000:]
    for name, p in procs.items():
        if name != 2:
            assert p.wait(timeout=30) == 0, name
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    runs = metrics["deployed"]["absent_steps"]
    assert list(runs) == ["2"], runs
    first, last = runs["2"][0]
    # absent from the kill on, up to the step whose status first said it was back (a late answer to that very
    # step counts it absent there, and the status of that step, published once it answered, says it is back)
    assert alive_at - 1 <= first <= noticed_at and noticed_at + 15 <= last <= back_at
    assert len(runs["2"]) == 1 and last < metrics["per_map"][0]["n_steps"] - 1, "the restarted agent never rejoined"
    assert "joined a running simulation" in (tmp_path / "agent_2_again.log").read_text()
    assert "agent 2 is back" in (tmp_path / "sim.log").read_text()
    deployed = metrics["deployed"]  # while agent 2 was absent the team ran at full speed (no wait per step)
    assert deployed["steps_per_s_with_absent"] >= 0.5 * deployed["steps_per_s_all_present"], deployed
    status.close()


def test_ctrl_c_on_the_launcher_stops_every_process(tmp_path):
    domain = fresh_domain()
    launcher = subprocess.Popen([sys.executable, "-m", "dmarl_tools.cli", "launch", "--policy", str(MODEL),
                                 "--out", str(tmp_path / "out"), "--domain", str(domain), "--horizon", "1000"],
                                env=ros.loopback_environment(),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    status = Status(domain)
    status.wait_step(5)
    pids = subprocess.run(["pgrep", "-f", "--", str(tmp_path / "out")], capture_output=True, text=True).stdout.split()
    pids = [pid for pid in pids if int(pid) != launcher.pid]
    assert len(pids) == 5  # the simulator and four agents
    for pid in pids:  # every node the launcher started discovers on loopback only
        environ = dict(e.split("=", 1) for e in Path(f"/proc/{pid}/environ").read_text().split("\0") if "=" in e)
        assert environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and environ["ROS_DOMAIN_ID"] == str(domain)
    launcher.send_signal(signal.SIGINT)
    out, err = launcher.communicate(timeout=30)
    assert launcher.returncode == 1 and "interrupted; every process was stopped" in err
    time.sleep(0.5)
    left = subprocess.run(["pgrep", "-f", "--", str(tmp_path / "out")], capture_output=True, text=True).stdout.split()
    assert left == [], f"processes left running: {left}"
    assert (tmp_path / "out" / "sim.log").exists()
    for k in range(4):  # each agent, stopped while it waited, wrote what it knew
        assert json.loads((tmp_path / "out" / f"agent_{k}.json").read_text())["steps"] >= 5
    # ... and so did the simulator: the run up to the step it was stopped at, and its picture
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    at = metrics["interrupted"]["at_step"]
    assert at >= 5 and metrics["per_map"][0]["n_steps"] == at and not metrics["per_map"][0]["success"]
    assert len(metrics["trajectories_yx"][0]) == at + 1 and (tmp_path / "out" / "final.png").stat().st_size > 0
    assert f"the run up to step {at} is in" in err
    status.close()


def test_a_launch_killed_mid_run_leaves_readable_files(tmp_path):
    """SIGKILL the launcher (and, as a crash would, its children): whatever was written is whole."""
    domain = fresh_domain()
    out = tmp_path / "out"
    launcher = subprocess.Popen([sys.executable, "-m", "dmarl_tools.cli", "launch", "--policy", str(MODEL),
                                 "--out", str(out), "--domain", str(domain), "--record", str(tmp_path / "r")],
                                env=ros.loopback_environment(),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    status = Status(domain)
    status.wait_step(80)
    pids = subprocess.run(["pgrep", "-f", "--", str(out)], capture_output=True, text=True).stdout.split()
    launcher.kill()
    for pid in pids:
        try:
            os.kill(int(pid), signal.SIGKILL)
        except ProcessLookupError:
            pass
    launcher.wait()
    for pid in pids:  # every child is gone before the files are read
        while Path(f"/proc/{pid}").exists() and "Z" not in Path(f"/proc/{pid}/stat").read_text().split()[2]:
            time.sleep(0.05)
    assert (out / "sim.log").exists() and all((out / f"agent_{k}.log").exists() for k in range(4))
    for path in out.iterdir():  # nothing half-written under a final name: complete JSON / PNG or not there
        if path.suffix == ".json":
            json.loads(path.read_text())
        elif path.suffix == ".png":
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    import struct

    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    part = tmp_path / "r" / "r_0.mcap.part"
    assert part.exists() and not (tmp_path / "r" / "r_0.mcap").exists()
    n = 0
    with open(part, "rb") as fh:  # a cut recording yields the messages of its finished chunks, then ends short
        try:
            for _ in NonSeekingReader(fh).iter_messages(log_time_order=False):
                n += 1
        except (McapError, struct.error, EOFError):
            pass  # the cut: the last chunk or the summary is missing
    assert n >= 80 * 4  # at least one pose per agent per step reached before the kill
    # and it can be finished into a complete, indexed MCAP that a seeking reader opens
    r = subprocess.run([sys.executable, "-m", "dmarl_tools.cli", "recording", "finish", str(part)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and f"({n} messages)" in r.stdout, r.stdout + r.stderr
    from mcap.reader import make_reader

    with open(tmp_path / "r" / "r_0.mcap", "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and sum(summary.statistics.channel_message_counts.values()) == n
    from rosbags.rosbag2 import Reader  # ... and a complete bag folder again, as rosbag2 reads it

    with Reader(tmp_path / "r") as bag:
        assert bag.message_count == n and "/agent_0/pose" in bag.topics
    status.close()


def test_the_launcher_reports_a_dead_simulator_and_keeps_the_files(tmp_path):
    domain = fresh_domain()
    out = tmp_path / "out"
    launcher = subprocess.Popen([sys.executable, "-m", "dmarl_tools.cli", "launch", "--policy", str(MODEL),
                                 "--out", str(out), "--domain", str(domain)], env=ros.loopback_environment(),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    status = Status(domain)
    status.wait_step(10)
    sim_pid = subprocess.run(["pgrep", "-f", "--", f"__node:=dmarl_sim .*{out}"], capture_output=True,
                             text=True).stdout.split()
    assert len(sim_pid) == 1
    os.kill(int(sim_pid[0]), signal.SIGKILL)
    _, err = launcher.communicate(timeout=60)
    assert launcher.returncode == 1
    assert "the simulator exited with code -9" in err
    assert (out / "sim.log").exists() and all((out / f"agent_{k}.log").exists() for k in range(4))
    for k in range(4):  # each agent exited on its own after the simulator went silent (sim_timeout 3 s; none
        # waited for an order), writing what it knew, whole
        assert "no message from the simulator for 3 s" in (out / f"agent_{k}.log").read_text()
        assert json.loads((out / f"agent_{k}.json").read_text())["steps"] >= 10
    status.close()


def test_an_agent_stopped_catches_up_and_rejoins(tmp_path):
    """SIGSTOP one agent past its 3 s simulator timeout while the team runs on: on SIGCONT it drains what was
    queued for it, sees the simulator is alive, skips to the current step and is waited for again."""
    domain = fresh_domain()
    procs, status = start_system(domain, tmp_path, 600, coverage_target=1.0)  # outlasts the stop (back near 260)
    status.wait_step(10)
    procs[1].send_signal(signal.SIGSTOP)
    stopped = time.monotonic()
    noticed_at = status.wait_absent(1)
    status.wait_step(noticed_at + 20)  # the team ran on without it
    time.sleep(max(0.0, 2 * 3.0 - (time.monotonic() - stopped)))  # stopped for twice its silence timeout at least
    procs[1].send_signal(signal.SIGCONT)
    assert procs["sim"].wait(timeout=240) == 0, (tmp_path / "sim.log").read_text()[-2000:]
    assert procs[1].wait(timeout=30) == 0, (tmp_path / "agent_1.log").read_text()[-2000:]
    log = (tmp_path / "agent_1.log").read_text()
    assert "fell behind: skipping" in log and "it is gone" not in log
    assert "agent 1 is back" in (tmp_path / "sim.log").read_text()
    runs = json.loads((tmp_path / "metrics.json").read_text())["deployed"]["absent_steps"]["1"]
    assert runs[-1][1] < 599, runs  # it answered again before the end
    status.close()


def test_an_agent_that_never_starts_is_named(tmp_path):
    domain = fresh_domain()
    procs = {"sim": start("dmarl_sim.sim_node", ["--params-file", write_params(tmp_path, 100), "-p",
                          "startup_timeout:=12.0"], tmp_path / "sim.log", domain)}
    for k in (0, 2, 3):  # agent 1 is never started
        procs[k] = agent(k, domain, tmp_path)
    assert procs["sim"].wait(timeout=60) == 3
    log = (tmp_path / "sim.log").read_text()
    assert "agents [1] never started" in log and "agents [0, 2, 3] run but did not report ready" in log, log
    # what a launcher adds to that failure reads the simulator's own words: each agent it names, with what it was
    # doing (asked before it is stopped: its CPU time, and where its main thread waits) and its log's end
    from dmarl_bringup.processes import where_stuck
    from dmarl_bringup.report import _named_agents

    stuck = {f"agent_{k}": where_stuck(procs[k], tmp_path / f"agent_{k}.log") for k in (0, 2, 3)}
    for k in (0, 2, 3):  # each waits in its handshake for the peer that never came
        pattern = r"[\d.]+ CPU-s in \d+ s, .* at .*, in .*dmarl_agent/agent_node.py:\d+ handshake.*"
        assert re.fullmatch(pattern, stuck[f"agent_{k}"]), stuck
        assert procs[k].poll() is None  # asking does not stop it
    plan = {"sim": ([], tmp_path / "sim.log", None, {}),
            **{f"agent_{k}": ([], tmp_path / f"agent_{k}.log", None, {}) for k in (0, 2, 3)}}
    named = _named_agents(plan, {}, stuck)
    for k in (0, 2, 3):
        assert f"agent_{k} was still running ({stuck[f'agent_{k}']}): " in named, named
        assert f"(see {tmp_path / f'agent_{k}.log'})" in named, named
    assert "(most recent call first)" in (tmp_path / "agent_0.log").read_text()  # the stacks are in the log, kept
    assert "most recent call first" not in named and 'File "' not in named  # the log's end: the agent's own words
    for k in (0, 2, 3):
        procs[k].terminate()
        procs[k].wait(timeout=30)


def test_the_lossy_radio_curve_summarises_deployed_runs_as_eval_does():
    """`dmarl reliability`'s rows: one deployed run per map and drop rate, summarised by `metrics.summarize`
    (failures at the horizon); nothing is lost at rate 0."""
    from dmarl_tools.reliability import degradation

    rows = degradation(MODEL, [0.0, 0.6], maps=1, horizon=60)
    assert [r["drop_rate"] for r in rows] == [0.0, 0.6]
    for r in rows:
        assert r["maps"] == 1 and len(r["per_map"]) == 1 and r["n_steps_std"] == 0.0
        assert r["n_steps_mean"] == r["per_map"][0] <= 60 and r["robustness"] in (0.0, 1.0)
        assert r["per_map"][0] == 60 or r["robustness"] == 1.0  # a map not explored counts the horizon
    assert rows[0]["maps_lost"] == 0 and rows[0]["maps_received"] > 0  # the team exchanged maps within 60 steps
    assert rows[1]["maps_lost"] + rows[1]["maps_received"] > 0


DISK_FILLS_UP = """set -u
mount -t tmpfs -o size=4m dmarl-full "$DISK"
"$PYTHON" -m dmarl_tools.cli launch --policy "$MODEL" --out "$DISK/run" --horizon 200 --domain "$DOMAIN" \\
    --record "$DISK/run/bag" >"$HOST/launch.out" 2>"$HOST/launch.err" &
pid=$!
for _ in $(seq 1 900); do grep -q running "$DISK/run/sim.log" 2>/dev/null && break; sleep 0.1; done
dd if=/dev/zero of="$DISK/filler" bs=64k 2>/dev/null  # the disk is full from here on
wait $pid
echo $? >"$HOST/rc"
rm "$DISK/filler"
cp -a "$DISK/run" "$HOST/run"
"""


def test_a_disk_that_fills_up_mid_run_keeps_what_was_written_and_names_what_was_lost(tmp_path):
    """`--out` on a disk that fills up while the run goes on (a 4 MB tmpfs in a mount namespace of the test's own,
    filled once the simulator runs): the run finishes, every process exits on its own, the launcher names what
    could not be written and what was kept, and gives the outcome from the simulator's final status; nothing
    half-written lies under a final name, and the recording keeps its finished chunks."""
    disk = tmp_path / "disk"
    disk.mkdir()
    env = {**ros.loopback_environment(), "DISK": str(disk), "HOST": str(tmp_path), "PYTHON": sys.executable,
           "MODEL": str(MODEL), "DOMAIN": str(fresh_domain())}
    subprocess.run(["unshare", "--mount", "sh", "-c", DISK_FILLS_UP], env=env, cwd=ROOT, timeout=180, check=True)
    err = (tmp_path / "launch.err").read_text()
    assert (tmp_path / "rc").read_text().strip() == "1", err
    assert "could not write" in err and "lost metrics.json" in err, err
    assert "kept" in err and "params.yaml" in err and "sim.log" in err and "step " in err, err
    run = tmp_path / "run"
    assert not (run / "metrics.json").exists()
    for result in run.glob("*.json"):
        json.loads(result.read_text())  # whatever was written is whole
    assert not [p.name for p in run.iterdir() if p.name.startswith(".")]  # no temporary file left behind
    assert "could not write" in (run / "sim.log").read_text() or "No space" in err
    assert (run / "bag" / "bag_0.mcap.part").exists() and "the recording was cut" in err, err


CHECKPOINT_ON_FULL_DISK = """set -eu
mount -t tmpfs -o size=1m dmarl-full "$DISK"
"$PYTHON" - <<'PY'
import os
from pathlib import Path
import torch
from dmarl_agent.checkpoint import load_training_state, save_training_state
out = Path(os.environ["DISK"]) / "train"
save_training_state(out, 1, {"w": torch.zeros(1000)}, {"step": 1})
try:
    save_training_state(out, 2, {"w": torch.zeros(400_000)}, {"step": 2})  # 1.6 MB: more than the disk holds
except OSError as exc:
    print("error:", exc)
tensors, state = load_training_state(out)
print("resumes from", state["iteration"], sorted(p.name for p in (out / "checkpoints").iterdir()))
PY
"""


def test_a_checkpoint_that_does_not_fit_on_the_disk_keeps_the_one_before(tmp_path):
    """A training state written to a disk that is full (a 1 MB tmpfs in the test's own mount namespace): the
    error says which iteration is lost and which checkpoint --resume continues from; that one still loads."""
    disk = tmp_path / "disk"
    disk.mkdir()
    r = subprocess.run(["unshare", "--mount", "sh", "-c", CHECKPOINT_ON_FULL_DISK], capture_output=True, text=True,
                       env={**os.environ, "DISK": str(disk), "PYTHON": sys.executable}, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "could not write the training state of iteration 2" in r.stdout and "No space left" in r.stdout, r.stdout
    assert "it_000001 is kept and --resume continues from it" in r.stdout, r.stdout
    assert "resumes from 1 ['LATEST', 'it_000001']" in r.stdout, r.stdout
