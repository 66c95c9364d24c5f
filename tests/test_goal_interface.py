"""The agent node's goal interface on DDS (`dmarl_agent --ros-args -p interface:=goal`): one agent node drives a
stand-in robot from outside the project (tests/standin_robot.py: rclpy only, SLAM-style map at 0.05 m with unknown
space, a PoseStamped, drives to each goal) until 90 % of its reachable free space is known; every goal lies on a
known free cell next to unknown space of a map the robot published last, the first within 30 s of start.
A primitive-action model is refused on this interface, naming why."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from ros_domains import fresh_domain

from dmarl_core.cells import FREE
from dmarl_core.maps import write_map_yaml
from dmarl_sim.slam_maps import SlamStyle, slam_style_map

pytestmark = pytest.mark.ros
HERE = Path(__file__).resolve().parent
AGENT = [sys.executable, "-m", "dmarl_agent.agent_node", "--ros-args"]


def test_one_agent_node_explores_a_standin_robot_through_goals(tmp_path):
    world = slam_style_map(np.random.default_rng(2), SlamStyle(width_px=300, height_px=300, blobs=0, speckle=0,
                                                               margin_px=5))
    write_map_yaml(tmp_path / "world.yaml", world, 0.05)
    assert (world == FREE).any()
    env = dict(os.environ, ROS_DOMAIN_ID=str(fresh_domain()))
    started = time.monotonic()
    robot = subprocess.Popen([sys.executable, str(HERE / "standin_robot.py"), str(tmp_path / "world.pgm"), "0.05",
                              str(tmp_path / "robot.json"), "--speed", "8", "--seconds", "120", "--ros-args", "-r",
                              "__ns:=/robot_0"], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    # every other parameter defaulted but the pace: the stand-in drives 16 x faster than a robot, so does the agent
    agent = subprocess.run(AGENT + ["-r", "__ns:=/robot_0", "-p", "interface:=goal", "-p", "policy:=case5_mates",
                                    "-p", "agent_id:=0", "-p", "decision_rate:=16.0", "-p", "exit_when_done:=true",
                                    "-p", f"out:={tmp_path / 'agent.json'}"],
                           env=env, capture_output=True, text=True, timeout=150)
    robot.terminate()  # the explorer is done: the robot writes what it did
    robot_log, _ = robot.communicate(timeout=30)
    assert agent.returncode == 0, agent.stderr[-3000:]
    assert robot.returncode == 0, robot_log[-3000:]
    record = json.loads((tmp_path / "robot.json").read_text())
    result = json.loads((tmp_path / "agent.json").read_text())
    assert record["final_coverage"] >= 0.9, (record["final_coverage"], record["coverage"][-5:],
                                             agent.stderr[-2000:], robot_log[-1000:])
    goals = record["goals"]
    assert goals and len(goals) == len(result["goals"]), (len(goals), len(result["goals"]))
    assert goals[0]["t"] <= 30.0 and time.monotonic() - started > goals[0]["t"]
    for g in goals:
        assert g["frame"] == "map" and g["reached"], g
        # a known-free frontier cell of the map the explorer decided on (the robot's last or the one before)
        assert any(m["value"] == 0 and m["unknown_within_one_metre"] for m in g["in_published_maps"]), g
    assert result["state"] == "done" and "done: no frontier left" in agent.stderr
    assert result["decision_seconds"]["count"] > 0 and result["rejected"] == {}


def test_a_primitive_model_is_refused_on_the_goal_interface(tmp_path):
    env = dict(os.environ, ROS_DOMAIN_ID=str(fresh_domain()))
    refused = subprocess.run(AGENT + ["-p", "interface:=goal", "-p", "policy:=case4"], env=env, capture_output=True,
                             text=True, timeout=120)
    assert refused.returncode == 2, refused.stderr
    assert "chooses primitive moves (one cell a step), which only the lockstep simulator can carry out" in \
        refused.stderr
    unknown = subprocess.run(AGENT + ["-p", "interface:=robot", "-p", "policy:=case5_mates"], env=env,
                             capture_output=True, text=True, timeout=120)
    assert unknown.returncode == 2 and "parameter interface must be one of ('step', 'goal'), got 'robot'" in \
        unknown.stderr
