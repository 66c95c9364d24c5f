"""`dmarl launch --realtime`: the real-time world node and agent nodes on the goal interface, each its own process
over DDS on /clock, faster than real time; the radio relays teammates only within r_c; faults at simulated times
(a robot killed, one that rejoins, maps that come late, relayed maps lost at a rate)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from dmarl_core.maps import write_map_yaml
from dmarl_sim.slam_maps import SlamStyle, slam_style_map

sys.path.insert(0, str(Path(__file__).parent))
from ros_domains import fresh_domain  # noqa: E402

pytestmark = pytest.mark.ros
DMARL = [sys.executable, "-m", "dmarl_tools.cli"]


@pytest.fixture(scope="module")
def small_map(tmp_path_factory) -> Path:
    pixels = slam_style_map(np.random.default_rng(4), SlamStyle(width_px=240, height_px=240, blobs=2, margin_px=5))
    return write_map_yaml(tmp_path_factory.mktemp("map") / "m.yaml", pixels, 0.05)


def launch(out: Path, *args: str) -> tuple[subprocess.CompletedProcess, dict]:
    r = subprocess.run(DMARL + ["launch", "--realtime", "--out", str(out), *args], capture_output=True, text=True,
                       timeout=240)
    assert r.returncode == 0, r.stdout + r.stderr
    return r, json.loads((out / "metrics.json").read_text())


def test_a_team_explores_the_realtime_world_over_dds_on_simulated_time(tmp_path, small_map):
    out = tmp_path / "run"
    r, m = launch(out, "--policy", "case5_mates", "--agents", "2", "--map", str(small_map), "--speed-up", "8",
                  "--comm-range", "5", "--record", str(tmp_path / "bag"))
    assert m["success"] and m["coverage"] >= 0.9 and 0 < m["seconds_to_target"] < m["settings"]["horizon"]
    assert "simulated s to 90% (reached" in r.stdout
    assert min(m["goals"]) >= 1 and sum(m["distance_m"]) > 5 and m["disturbed"] == {}
    assert m["real_time_factor"] > 4  # faster than real time: simulated seconds per wall second
    for k, agent in m["agent_nodes"].items():  # each agent decided at 2 Hz of simulated time, not of the wall
        assert 1.5 <= agent["decision_seconds"]["count"] / m["simulated_seconds"] <= 2.5, (k, agent)
        assert agent["rejected"] == {}
    assert m["rejected"] == {}
    assert (out / "final.png").stat().st_size > 10_000
    info = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert counts["/clock"] > 100 and counts["/robot_0/map"] >= 10 and counts["/robot_1/goal_pose"] >= 1
    assert counts["/radio/robot_0/robot_1/pose"] >= 1  # a teammate is heard where the radio relays it


def test_the_others_finish_when_robots_are_killed_one_rejoins_maps_come_late_and_the_radio_loses_them(tmp_path,
                                                                                                   small_map):
    """Robot 2's agent is SIGKILLed for good, robot 1's is killed and started again; every map comes 2 simulated s
    late and the radio loses half the relayed maps: the team still knows 90 %."""
    _, m = launch(tmp_path / "run", "--policy", "frontier", "--agents", "3", "--map", str(small_map),
                  "--speed-up", "4", "--kill", "2@3", "--kill", "1@4", "--rejoin", "1@8", "--map-latency", "2",
                  "--drop-rate", "0.5")
    assert m["success"], m["end"]
    faults = {(f["kind"], f["robot"]): f["at_s"] for f in m["launch"]["faults"]}
    assert sorted(faults) == [("kill", 1), ("kill", 2), ("rejoin", 1)]
    assert all(g["t"] <= faults[("kill", 2)] + 1 for g in m["goal_log"][2])  # none from robot 2 once killed
    assert any(g["t"] > faults[("rejoin", 1)] for g in m["goal_log"][1])  # robot 1's new process sent goals
    assert m["launch"]["died"] == {} and m["disturbed"] == {}  # faults asked for, not deaths
    assert sorted(m["agent_nodes"]) == ["0", "1"]  # the agent killed for good wrote nothing; the others did
    assert m["settings"]["map_latency"] == 2.0 and m["settings"]["drop_rate"] == 0.5
    assert m["policy"] == "nearest-frontier"


def test_the_radio_relays_only_within_range_and_loses_at_its_rate(small_map):
    """The world node's radio in this process: a shared map from robot 0 reaches robot 1 while the two are within
    r_c, never beyond, and is lost at drop_rate; maps come `map_latency` late."""
    import rclpy
    from rclpy.parameter import Parameter

    from dmarl_msgs_py import ros
    from dmarl_sim.realtime_node import RealtimeWorldNode

    context = ros.init(None, fresh_domain())
    try:
        node = RealtimeWorldNode(context, parameter_overrides=[
            Parameter("map", value=str(small_map)), Parameter("num_agents", value=2),
            Parameter("drop_rate", value=0.3), Parameter("map_latency", value=2.0)])
        from nav_msgs.msg import OccupancyGrid

        robots = node.world.robots
        robots[1].x, robots[1].y = robots[0].x + 1.0, robots[0].y  # 1 m apart: in range
        for _ in range(400):
            node._on_shared(0, OccupancyGrid())
        ex = node.exchanges
        assert ex["sent"] == 400 and ex["out_of_range"] == 0 and 80 <= ex["lost"] <= 160  # 30 % of 400
        robots[1].x = robots[0].x + 6.0  # beyond r_c (5 m)
        node._on_shared(0, OccupancyGrid())
        assert node.exchanges["out_of_range"] == 1 and node.exchanges["delivered"] == 400 - ex["lost"]
        published = []  # (when the map was taken, when it went out), simulated s
        node.map_pubs[0].publish = lambda msg: published.append((msg.header.stamp.sec, round(node.world.t, 1)))
        node._publish_maps()  # t = 0: taken, due at 2 s
        for _ in range(25):  # to 2.5 simulated s: the map of 0 s is out at 2 s, the one of 1 s (due 3 s) not yet
            node.world.tick()
            node.ticks += 1
            node._publish_maps()
        assert published == [(0, 2.0)]
    finally:
        rclpy.shutdown(context=context)
