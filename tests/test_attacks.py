"""What a clumsy user or an outsider on the domain tries (issue: nothing from outside steers the run, nothing
malformed crashes it, no fault loses a result): malformed but well-typed messages, forged status, bad launch
values, hostile map files, two launches at once."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ros_agents import MODEL, Feed, agent_node, close
from ros_domains import fresh_domain
from std_msgs.msg import String

from dmarl_agent.checkpoint import CheckpointError, read_config
from dmarl_agent.policy import load_policy
from dmarl_bringup.launch import LaunchRequest, launch
from dmarl_core.maps import MapFileError, read_map_yaml, write_map_yaml
from dmarl_msgs_py import ros, topics
from dmarl_msgs_py.grid import cell_to_pose, grid_to_msg, stamp_of, transmission_to_msg
from dmarl_sim.evaluation import evaluate
from dmarl_sim.testmaps import load_testset

pytestmark = pytest.mark.ros  # real DDS processes (or a colcon build): `pytest -m "not ros"` skips them

PEER = Path(__file__).with_name("ros_peer.py")
DMARL = [sys.executable, "-m", "dmarl_tools.cli"]


def _subscription(node, topic) -> Feed:
    return Feed(next(s for s in node.subscriptions if s.topic_name == topic))


def test_malformed_messages_change_no_state_of_an_agent():
    node = agent_node(0)
    node.sim_step = 3
    local = _subscription(node, "/agent_0/local_map")
    empty = grid_to_msg(np.zeros((1, 1), np.int8), stamp=stamp_of(3))
    empty.info.width = empty.info.height = 0
    empty.data = []
    for msg in (empty, grid_to_msg(np.zeros((10, 10), np.int8), stamp=stamp_of(3)),
                grid_to_msg(np.zeros((1, 1), np.int8), stamp=stamp_of(3)),
                grid_to_msg(np.zeros((50, 50), np.int8), stamp=stamp_of(10**6))):
        local.callback(msg)
    _subscription(node, "/agent_0/pose").callback(cell_to_pose(10**9, 10**9, 0.5, stamp_of(3)))
    _subscription(node, "/agent_1/global_map").callback(grid_to_msg(np.zeros((10, 10), np.int8), stamp=stamp_of(3)))
    _subscription(node, "/exploration_status").callback(String(data='{"step": 50.0, "done": true}'))
    assert node.obs == {} and node.partners == {} and node.inbox == {} and not node.run_ended() and node.step == 0
    kinds = {kind for (_, kind) in node.rejections.counts}
    assert {"wrong size", "step out of window", "pose off the map", "bad status"} <= kinds, kinds
    assert not any(k.startswith("handler error") for k in kinds)
    # the right messages still go through
    local.callback(grid_to_msg(np.full((50, 50), 2, np.int8), stamp=stamp_of(3)))
    assert node.obs[3]["local_map"].shape == (50, 50)
    close(node)


def launch_beside(outsider_args: list[str], tmp_path: Path, horizon: int) -> dict:
    """A launch on test map 0 while an outsider process (`python OUTSIDER_ARGS`) acts on the run's domain; asserts
    that the run is the in-process run, step for step, and that every agent exited 0. Returns its metrics, with
    what the outsider printed after "attacking" under "outsider_said" (for the tests' messages)."""
    domain = fresh_domain()
    outsider = subprocess.Popen([sys.executable, *outsider_args], env=ros.loopback_environment(domain=domain),
                                stdout=subprocess.PIPE, text=True)
    assert outsider.stdout.readline().strip() == "attacking"
    try:
        metrics = launch(LaunchRequest(MODEL, tmp_path / "run", test_map=0, domain=domain, horizon=horizon,
                                       progress=False,
                                       exchange_timeout=3.0))
        assert outsider.poll() is None, f"the outsider stopped before the run ended (code {outsider.returncode})"
    finally:
        outsider.kill()
    said = outsider.communicate(timeout=30)[0]
    policy = load_policy(MODEL)
    ref = evaluate(policy, policy.cfg.replace(horizon=horizon), load_testset(limit=1))
    assert metrics["per_map"][0] == ref["per_map"][0]
    np.testing.assert_array_equal(np.array(metrics["trajectories_yx"]), ref["_recorded"]["trajectories"])
    assert all(code == 0 for code in metrics["launch"]["agent_exit_codes"].values())
    return {**metrics, "outsider_said": said}


def test_a_malformed_flood_during_a_launch_changes_nothing(tmp_path):
    """An outsider on the run's own topics and QoS floods every topic an agent reads, 50 rounds a second, with
    0x0, 10x10, 1x1 maps, maps stamped step 10^6, poses at cell 10^9 and a status {"step": 50.0, "done": true}:
    the run is the in-process run, step for step (the full-rate floods are measured by `dmarl bench flood`)."""
    metrics = launch_beside(["-m", "dmarl_tools.flood", "malformed", "60", "4", "50"], tmp_path, horizon=150)
    rejected = json.loads((tmp_path / "run" / "agent_0.json").read_text())["rejected"]
    # refused by length, by stamp; a pose stamped at an old step is dropped unread, as any stale message
    assert any("wrong size" in k for k in rejected) and any("step out of window" in k for k in rejected), rejected
    assert metrics["disturbed"]["agents_rejected"]["0"] == rejected  # reported as disturbed, never as clean


@pytest.mark.parametrize("args,message", [
    (["--seed", "-1"], "--seed and --map-seed must be >= 0"),
    (["--map-seed", "-1"], "--seed and --map-seed must be >= 0"),
    (["--test-map", "99"], "--test-map must be in 0..24, got 99"),
    (["--drop-rate", "2"], "--drop-rate must be in [0, 1), got 2.0"),
    (["--domain", "300"], "domain must be in 0..232, got 300"),
    (["--agents", "3"], "has actors for 4 agents"),
])
def test_bad_launch_values_are_named_before_anything_starts(args, message, tmp_path, capsys):
    from dmarl_tools.cli import main  # in this process: the refusal comes before any process would start

    code = main(["launch", "--policy", str(MODEL), "--out", str(tmp_path / "o"), *args])
    err = capsys.readouterr().err
    assert code == 1 and message in err, err
    assert not (tmp_path / "o" / "sim.log").exists()  # refused before any process was started


def test_bad_places_and_environment_are_named(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    (tmp_path / "empty").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "elsewhere")  # a bag through a link could be written anywhere
    cases = [(["--out", str(tmp_path / "file")], {}, "is a file; name a folder"),
             (["--record", str(tmp_path)], {}, "it exists; name a new bag folder"),
             (["--record", str(tmp_path / "empty")], {}, "it exists; name a new bag folder"),
             (["--record", str(tmp_path / "link")], {}, "it is a link; name a new bag folder"),
             (["--record", str(tmp_path / "run.mcap")], {}, "name a bag folder (as `ros2 bag record -o` does)"),
             ([], {"ROS_DOMAIN_ID": "abc"}, "ROS_DOMAIN_ID must be an integer")]
    from dmarl_tools.cli import main  # in this process: each is refused before any process would start

    for args, env, message in cases:
        with pytest.MonkeyPatch.context() as patch:
            for key, value in env.items():
                patch.setenv(key, value)
            code = main(["launch", "--policy", str(MODEL), *args])
        err = capsys.readouterr().err
        assert code == 1 and message in err, (args, err)


def test_hostile_map_files_are_refused_with_a_message(tmp_path):
    grid = np.zeros((8, 8), np.int8)
    good = write_map_yaml(tmp_path / "m.yaml", grid, 0.5)
    text = good.read_text()
    os.mkfifo(tmp_path / "fifo")
    for image, message in (("/dev/zero", "is not a regular file"), ("fifo", "is not a regular file"),
                           (".", "is not a regular file"), ("/etc/passwd", "not a PGM image")):
        bad = tmp_path / "bad.yaml"
        bad.write_text(text.replace("image: m.pgm", f"image: {image}"))
        with pytest.raises(MapFileError, match=message) as info:
            read_map_yaml(bad)
        assert "root:" not in str(info.value)  # never quotes the file it refused
    # the YAML itself: a device, a FIFO or a folder is never read, nor a file far larger than a map_server YAML
    (tmp_path / "huge.yaml").write_text(text + "#" * 100_000 + "\n")
    for yaml_path, message in (("/dev/zero", "not a regular file"), (tmp_path / "fifo", "not a regular file"),
                               (tmp_path, "not a regular file"), (tmp_path / "huge.yaml", "more than a map_server")):
        with pytest.raises(MapFileError, match=message):
            read_map_yaml(yaml_path)
    for line, message in (("free_thresh: [1]", "free_thresh must be a number in"),
                          ("negate: yes please", "negate must be 0 or 1")):
        bad = tmp_path / "bad2.yaml"
        key = line.split(":")[0]
        bad.write_text("\n".join(x for x in text.splitlines() if not x.startswith(key)) + f"\n{line}\n")
        with pytest.raises(MapFileError, match=message):
            read_map_yaml(bad)


def test_a_config_json_that_is_not_an_object_is_named(tmp_path):
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "config.json").write_text("[1, 2]")
    with pytest.raises(CheckpointError, match="expected a JSON object, got list"):
        read_config(tmp_path / "m")


def test_two_launches_at_once_never_meet(tmp_path):
    """Without --domain each launch holds a domain of its own, so they cannot cross-talk."""
    env = {k: v for k, v in ros.loopback_environment().items() if k != "ROS_DOMAIN_ID"}
    procs = [subprocess.Popen(DMARL + ["launch", "--policy", str(MODEL), "--out", str(tmp_path / f"run{i}"),
                                       "--test-map", str(i), "--horizon", "60"], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in (0, 1)]
    errors = [p.communicate(timeout=240)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], errors
    metrics = [json.loads((tmp_path / f"run{i}" / "metrics.json").read_text()) for i in (0, 1)]
    domains = [m["launch"]["domain"] for m in metrics]
    assert domains[0] != domains[1] and all(d in ros.RUN_DOMAINS for d in domains)  # ports below the ephemeral range
    policy = load_policy(MODEL)
    for i in (0, 1):
        ref = evaluate(policy, policy.cfg.replace(horizon=60), load_testset(limit=2)[i:i + 1])
        assert metrics[i]["per_map"][0] == ref["per_map"][0] and metrics[i]["deployed"]["missing_actions"] == []
    params = [(tmp_path / f"run{i}" / "params.yaml").read_text() for i in (0, 1)]
    assert params[0] != params[1]


def test_a_forged_status_is_data_not_an_order(tmp_path):
    """A status is only ever a report: an agent whose observations go on keeps acting whatever a status says."""
    node = agent_node(0)
    status = _subscription(node, "/exploration_status")
    node.step = 20
    status.callback(String(data='{"step": 3, "done": true}'))  # an old step: not even a report of this run
    assert not node.run_ended()
    for forged in ('{"step": 1000, "done": true}', '{"step": 20, "done": true, "success": true, "coverage": 0.91}'):
        status.callback(String(data=forged))
        assert node.run_ended()  # reported: silence from now on would be the end, not a lost simulator
    # ... but the observations of step 20 still come, and the agent decides on them
    local = _subscription(node, "/agent_0/local_map")
    trans = _subscription(node, "/agent_0/transmission_map")
    grid = np.full((50, 50), 2, np.int8)
    grid[10:15, 10:15] = 0
    local.callback(grid_to_msg(grid, stamp=stamp_of(20)))
    trans.callback(transmission_to_msg(np.where(np.arange(2500).reshape(50, 50) == 612, 1, 0).astype(np.int8),
                                       np.ones((50, 50), bool), 0.5, stamp_of(20)))
    _subscription(node, "/agent_0/pose").callback(cell_to_pose(12, 12, 0.5, stamp_of(20)))
    assert node._complete_steps() == [20]
    close(node)


def test_forged_ends_of_the_run_during_a_launch_change_nothing(tmp_path):
    """An outsider says, again and again, that the run is over (at the horizon, and with success at every step),
    and holds a silent publisher on /agent_0/action from before the start: the agents live by their observations,
    so the run starts, is the in-process run and every agent exits 0; the squatter is reported (disturbed)."""
    metrics = launch_beside([str(PEER), "forge-done", "60"], tmp_path, horizon=80)
    assert metrics["deployed"]["missing_actions"] == []
    assert "/agent_0/action" in metrics["disturbed"]["crowded_action_topics"]
    for k in range(4):
        assert json.loads((tmp_path / "run" / f"agent_{k}.json").read_text())["steps"] == 80


def test_one_forged_observation_far_ahead_does_not_knock_an_agent_out(tmp_path):
    """A status and agent 0's whole observation for step 10⁶, sent once the run is at step 30: agent 0 skips to
    it, finds that the simulator and its peers go on at the older steps, goes back with its map and memory as they
    were (counted, the run disturbed) and acts to the end: the run is the in-process run, step for step."""
    metrics = launch_beside([str(PEER), "forge-future", "30", "90"], tmp_path, horizon=400)
    agent = json.loads((tmp_path / "run" / "agent_0.json").read_text())
    assert "forged step" in metrics["outsider_said"], "the forger never saw the run reach step 30"
    assert agent["forged_skips"] >= 1, (metrics["outsider_said"], {k: v for k, v in agent.items() if k != "global_map"})
    assert metrics["disturbed"]["agents_forged_skips"] == {"0": agent["forged_skips"]}


def test_a_second_world_is_rejected_and_counted_never_adopted():
    node = agent_node(0, world=None)
    world = _subscription(node, "/map")
    world.callback(grid_to_msg(np.zeros((50, 50), np.int8), 0.5, origin_xy=(1.0, 2.0)))
    assert node.world == (50, 50) and node.origin == (1.0, 2.0)
    world.callback(grid_to_msg(np.zeros((50, 50), np.int8), 0.5, origin_xy=(101.0, 2.0)))  # moved 100 m
    world.callback(grid_to_msg(np.zeros((60, 60), np.int8), 0.5, origin_xy=(1.0, 2.0)))  # another size
    world.callback(grid_to_msg(np.ones((50, 50), np.int8), 0.5, origin_xy=(1.0, 2.0)))  # the same world again
    assert node.world == (50, 50) and node.origin == (1.0, 2.0)
    kinds = {kind: n for (_, kind), n in node.rejections.counts.items()}
    assert kinds == {"world changed": 2}, kinds
    # a pose on the real world is still on the map
    _subscription(node, "/agent_0/pose").callback(cell_to_pose(3, 4, 0.5, stamp_of(0), origin_xy=(1.0, 2.0)))
    assert node.obs[0]["pose"] == (3, 4)
    close(node)


def test_a_forged_ready_does_not_start_the_simulator(tmp_path):
    """An outsider says "ready" for all four agents: the simulator does not start without agents that read it."""
    domain = fresh_domain()
    forger = subprocess.Popen([sys.executable, str(PEER), "forge-ready", "30"], env=ros.loopback_environment(
        domain=domain))
    sim = subprocess.run([sys.executable, "-m", "dmarl_sim.sim_node", "--ros-args", "-p", "startup_timeout:=8.0",
                          "-p", f"out:={tmp_path / 'metrics.json'}"], env=ros.loopback_environment(domain=domain),
                         capture_output=True, text=True, timeout=60)
    forger.kill()
    assert sim.returncode == 3 and "running" not in sim.stderr, sim.stderr
    assert not (tmp_path / "metrics.json").exists()


def test_two_different_messages_for_one_role_and_step_are_reported_the_first_kept():
    """Without authentication an outsider's well-formed observation can still arrive; it never replaces the one
    already taken for that step, and the agent reports the conflict (the launcher then marks the run disturbed)."""
    node = agent_node(0)
    node.sim_step = 2
    pose = _subscription(node, "/agent_0/pose")
    pose.callback(cell_to_pose(5, 6, 0.5, stamp_of(2)))
    pose.callback(cell_to_pose(5, 6, 0.5, stamp_of(2)))  # the same message again: no conflict
    pose.callback(cell_to_pose(40, 40, 0.5, stamp_of(2)))  # another pose for step 2
    local = _subscription(node, "/agent_0/local_map")
    local.callback(grid_to_msg(np.full((50, 50), 2, np.int8), stamp=stamp_of(2)))
    local.callback(grid_to_msg(np.zeros((50, 50), np.int8), stamp=stamp_of(2)))
    assert node.obs[2]["pose"] == (5, 6) and (node.obs[2]["local_map"] == 2).all()
    assert node.conflicting == {"pose": 1, "local_map": 1}
    close(node)


def test_a_second_different_action_for_an_agent_and_step_is_counted_and_the_first_kept():
    from dmarl_sim.sim_node import SimNode

    context = ros.init(None, fresh_domain())
    sim = SimNode(context, ros.Stopper())
    try:
        sim._on_action(1, topics.action_msg(0, 1, 3))
        sim._on_action(1, topics.action_msg(0, 1, 3))  # the same again: no conflict
        sim._on_action(1, topics.action_msg(0, 1, 8))  # someone else speaks for agent 1
        assert sim.actions[0] == {1: 3} and sim.conflicting == {1: 1}
        per_map = {"map": "m", "n_steps": 0, "success": False, "jaccard": 1.0, "ig": 0, "collisions": 0,
                   "comm_events": 0, "coverage": 0.0}
        assert sim.metrics(per_map)["deployed"]["conflicting_actions"] == {"1": 1}
    finally:
        sim.destroy_node()
        import rclpy

        rclpy.shutdown(context=context)


def test_agents_that_refuse_a_model_at_start_stop_the_launch_at_once_and_say_why(tmp_path):
    """NaN weights with their sha256 updated pass the launcher's hash check, then every agent refuses them (exit 2,
    naming the file): the launcher stops the run then, with the agent's reason, not after the start-up timeout."""
    import hashlib
    import shutil
    import time

    from safetensors.torch import load_file, save_file

    model = Path(shutil.copytree(MODEL, tmp_path / "model"))
    meta = json.loads((model / "config.json").read_text())
    actor = model / meta.get("weights_dir", ".") / "actor_0.safetensors"
    tensors = load_file(str(actor))
    name = next(iter(tensors))
    tensors[name].view(-1)[0] = float("nan")
    save_file(tensors, str(actor))
    meta["files"]["actor_0.safetensors"] = hashlib.sha256(actor.read_bytes()).hexdigest()
    (model / "config.json").write_text(json.dumps(meta))
    started = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "dmarl_tools.cli", "launch", "--policy", str(model),
                        "--out", str(tmp_path / "o"), "--horizon", "20"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 1, r.stderr
    assert "refused to start (exit code 2)" in r.stderr and "non-finite values" in r.stderr, r.stderr
    assert time.monotonic() - started < 40  # the start-up timeout is 60 s
