"""The ROS 2 layer the nodes share (rclpy, Fast DDS, loopback): processes talk, latched maps reach late joiners,
malformed messages are rejected and counted, SIGTERM stops a node cleanly, and every process stays on loopback."""

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest
import rclpy
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from ros_domains import fresh_domain

from dmarl_msgs_py import qos, ros
from dmarl_msgs_py.grid import grid_from_msg
from dmarl_msgs_py.validate import Rejections, finite_pose

pytestmark = pytest.mark.ros  # real DDS processes (or a colcon build): `pytest -m "not ros"` skips them

ROOT = Path(__file__).resolve().parents[1]
PEER = Path(__file__).with_name("ros_peer.py")


@pytest.fixture
def domain():
    return fresh_domain()


@pytest.fixture
def ros_node(domain):
    context = ros.init(None, domain)
    node = Node("probe", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    yield node, executor
    node.destroy_node()
    rclpy.shutdown(context=context)


def peer(domain, *args, **kwargs):
    env = ros.loopback_environment(domain=domain)
    return subprocess.Popen([sys.executable, str(PEER), *map(str, args)], env=env, text=True, **kwargs)


def test_publish_and_subscribe_between_processes(domain, ros_node):
    node, executor = ros_node
    got = []
    node.create_subscription(OccupancyGrid, "/probe/map", lambda m: got.append(grid_from_msg(m)), qos.DEFAULT)
    proc = peer(domain, "maps", 50)
    ros.spin_until(executor, lambda: len(got) >= 50, 30)
    proc.wait(timeout=30)
    assert len(got) == 50
    assert [int(g[0, 0]) for g in got] == [i % 3 for i in range(50)] and got[0].shape == (50, 50)


def test_late_joining_subscriber_gets_the_last_transient_local_map(domain, ros_node):
    node, executor = ros_node
    proc = peer(domain, "latched", 10, stdout=subprocess.PIPE)
    assert proc.stdout.readline().strip() == "published"  # the publisher has published before we subscribe
    got = []
    node.create_subscription(OccupancyGrid, "/probe/latched", lambda m: got.append(grid_from_msg(m)), qos.MAP)
    ros.spin_until(executor, lambda: bool(got), 15)
    proc.kill()
    assert len(got) == 1 and int(got[0][0, 0]) == 2  # keep-last 1: only the newest


def test_malformed_messages_are_rejected_counted_and_the_node_keeps_running(domain, ros_node, capfd):
    node, executor = ros_node
    rejections = Rejections(node.get_logger())
    grids, poses = [], []
    node.create_subscription(OccupancyGrid, "/probe/map", rejections.guard("/probe/map", grids.append, grid_from_msg),
                             qos.DEFAULT)
    node.create_subscription(PoseStamped, "/probe/pose", rejections.guard("/probe/pose", poses.append, finite_pose),
                             qos.DEFAULT)
    proc = peer(domain, "hostile")
    ros.spin_until(executor, lambda: len(grids) >= 1 and len(poses) >= 1, 30)
    ros.spin_until(executor, None, 0.5)
    proc.wait(timeout=30)
    assert len(grids) == 1 and grids[0].info.width == 4
    assert len(poses) == 1 and poses[0].pose.position.x == 1.5
    assert rejections.counts[("/probe/map", "size mismatch")] == 3
    assert rejections.counts[("/probe/map", "illegal value")] == 1
    assert rejections.counts[("/probe/pose", "non-finite pose")] == 1
    err = capfd.readouterr().err
    assert err.count("rejected a message on /probe/map: size mismatch") == 1  # logged once per kind


def test_a_handler_error_is_counted_not_raised(ros_node):
    node, _ = ros_node
    rejections = Rejections(node.get_logger())
    callback = rejections.guard("/t", lambda m: 1 / 0)
    callback(object())
    assert rejections.counts == {("/t", "handler error ZeroDivisionError"): 1}


def test_sigterm_stops_a_spinning_node_cleanly(domain):
    proc = peer(domain, "spin", stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout.readline().strip() == "spinning"
    proc.terminate()
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0 and "clean exit" in out, err


def test_loopback_is_the_default_and_a_chosen_range_is_kept(monkeypatch):
    monkeypatch.delenv("ROS_AUTOMATIC_DISCOVERY_RANGE", raising=False)
    env = ros.loopback_environment(domain=7)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and env["ROS_DOMAIN_ID"] == "7"
    assert env["RMW_IMPLEMENTATION"] == "rmw_fastrtps_cpp"
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    assert ros.loopback_environment()["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"  # the user asked for it
    with pytest.raises(ValueError, match="ROS_DOMAIN_ID must be an integer"):
        monkeypatch.setenv("ROS_DOMAIN_ID", "abc")
        ros.domain_id()
    with pytest.raises(ValueError, match="domain must be in 0..232, got 300"):
        ros.domain_id(300)


def test_every_child_process_is_started_with_the_loopback_environment():
    """Static check: each subprocess the project starts gets `env=` built by ros.loopback_environment."""
    offenders = []
    for path in (ROOT / "src").rglob("*.py"):
        tree = ast.parse(path.read_text())
        for call in ast.walk(tree):
            if isinstance(call, ast.Call) and getattr(call.func, "attr", "") in ("Popen", "run") and \
                    getattr(call.func.value, "id", "") == "subprocess":
                if not any(k.arg == "env" for k in call.keywords):
                    offenders.append(f"{path.relative_to(ROOT)}:{call.lineno}")
    assert offenders == [], offenders
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"  # this test process (conftest)


def test_the_projects_fast_dds_profile_is_the_default_and_a_users_own_is_kept(tmp_path, monkeypatch):
    import xml.etree.ElementTree as ET

    fastdds = "{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}"
    writer = ET.parse(ros.FASTDDS_PROFILE_FILE).getroot().find(f"{fastdds}data_writer")
    assert writer.get("is_default_profile") == "true"
    period = writer.find(f"{fastdds}times/{fastdds}heartbeatPeriod")
    assert (period.findtext(f"{fastdds}sec"), period.findtext(f"{fastdds}nanosec")) == ("0", "50000000")
    monkeypatch.chdir(tmp_path)
    clean = {k: v for k, v in os.environ.items() if k not in ros.PROFILE_ENVS}
    assert ros.loopback_environment(clean)["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(ros.FASTDDS_PROFILE_FILE)
    for name in ros.PROFILE_ENVS:  # a profile the user set is theirs
        env = ros.loopback_environment({**clean, name: "/robot/fastdds.xml"})
        assert env[name] == "/robot/fastdds.xml" and not (set(ros.PROFILE_ENVS) - {name}) & set(env)
    (tmp_path / "DEFAULT_FASTRTPS_PROFILES.xml").write_text("<profiles/>")  # so is one Fast DDS finds in the cwd
    assert not set(ros.PROFILE_ENVS) & set(ros.loopback_environment(clean))


def test_bench_ros_keys(tmp_path):
    import json

    out = tmp_path / "ros.json"
    r = subprocess.run([sys.executable, "-m", "dmarl_tools.cli", "bench", "ros", "--seconds", "0.3", "--out", str(out)],
                       capture_output=True, text=True, timeout=180, env=ros.loopback_environment())
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    assert {"to_msg_us", "from_msg_us", "serialize_deserialize_us", "msgs_per_s_50", "msgs_per_s_200"} <= set(data)
    for size in ("50x50", "200x200"):
        detail = data["detail"][size]
        assert 0 < detail["received"] <= detail["sent"]  # the subscriber cannot count more than was sent
        assert all(data[key][size] > 0 for key in ("to_msg_us", "naive_to_msg_us", "from_msg_us"))
    # the figures are what the benchmark prints; how fast is read from it, never asserted by a timed test
    assert json.loads(r.stdout[r.stdout.index("{"):]) == data


def test_start_up_parameters_are_read_only_and_the_run_time_ones_act():
    """`set_parameters` on a running agent: the world's and the policy's parameters are refused (read-only
    descriptors), a timeout may change and the node then uses the new value, recorded, and the run is reported as
    disturbed; a bad new value is refused."""
    from rclpy.parameter import Parameter
    from ros_agents import agent_node, close

    node = agent_node(0)
    try:
        for name, value in (("grid_size", 7), ("comm_range", 99.0), ("policy", "elsewhere"), ("seed", 3)):
            result = node.set_parameters([Parameter(name, value=value)])[0]
            assert not result.successful and "read-only" in result.reason, (name, result.reason)
            descriptor = node.describe_parameter(name)
            assert descriptor.read_only and "(read-only)" in descriptor.description
        assert node.get_parameter("grid_size").value == 50 and node.brain.cfg.grid_size == 50
        assert node.set_parameters([Parameter("exchange_timeout", value=2.5)])[0].successful
        assert node.exchange_timeout == 2.5 and not node.describe_parameter("exchange_timeout").read_only
        bad = node.set_parameters([Parameter("sim_timeout", value=-1.0)])[0]
        assert not bad.successful and "must be > 0" in bad.reason and node.sim_timeout > 0
        from dmarl_bringup.report import disturbances
        from dmarl_msgs_py.params import run_time_changes

        changes = run_time_changes(node)  # the accepted change is recorded, the refused one is not
        assert [(c["parameter"], c["value"]) for c in changes] == [("exchange_timeout", 2.5)]
        metrics = {"deployed": {"rejected": {}, "missing_actions": [], "absent_steps": {}, "stale_actions": 0,
                                "crowded_action_topics": {}}, "launch": {"died": {}}}
        assert disturbances(metrics, {0: {"agent": 0, "parameter_changes": changes}})["parameter_changes"] == {
            "agent_0": changes}  # and the run is reported disturbed
    finally:
        close(node)
