"""Real DDS traffic between OS processes on loopback."""

import ast
import subprocess
import sys
import time
from pathlib import Path

import pytest
from dds_domains import fresh_domain

from dmarl_msgs_py import dds
from dmarl_msgs_py.grid import grid_from_msg
from dmarl_msgs_py.msg import OccupancyGrid, PoseStamped
from dmarl_msgs_py.node import Node
from dmarl_msgs_py.validate import finite_pose

ROOT = Path(__file__).resolve().parents[1]
PEER = str(Path(__file__).with_name("dds_peer.py"))


@pytest.fixture
def domain():
    """A domain id of its own per test, so parallel tests do not cross-talk."""
    return fresh_domain()


def peer(*args):
    return subprocess.Popen([sys.executable, PEER, *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def test_publish_and_subscribe_between_processes(domain):
    node = Node("listener", domain_id=domain)
    got = []
    node.create_subscription(OccupancyGrid, "/probe/map", lambda m: got.append(grid_from_msg(m)[0, 0]))
    proc = peer("maps", domain, 200)
    node.spin(until=lambda: len(got) >= 200, timeout_s=20)
    proc.wait(timeout=20)
    assert proc.returncode == 0, proc.stderr.read()
    assert got == [i % 3 for i in range(200)]
    node.close()


def test_late_joining_subscriber_gets_the_last_transient_local_map(domain):
    proc = peer("latched", domain, 6)
    assert proc.stdout.readline().strip() == "published"
    time.sleep(0.3)
    node = Node("late", domain_id=domain)
    got = []
    node.create_subscription(OccupancyGrid, "/probe/latched", lambda m: got.append(grid_from_msg(m)), qos="map")
    node.spin(until=lambda: bool(got), timeout_s=10)
    proc.kill()
    assert len(got) == 1 and (got[0] == 2).all()  # keep-last 1: only the last of the three
    node.close()


def test_malformed_samples_are_rejected_counted_and_the_node_keeps_running(domain, capfd):
    node = Node("guarded", domain_id=domain)
    grids, poses = [], []
    node.create_subscription(OccupancyGrid, "/probe/map", grids.append, validate=grid_from_msg)
    node.create_subscription(PoseStamped, "/probe/pose", poses.append, validate=finite_pose)
    proc = peer("hostile", domain)
    node.spin(until=lambda: len(grids) >= 1 and len(poses) >= 1, timeout_s=20)
    node.spin(timeout_s=0.5)
    proc.wait(timeout=20)
    assert len(grids) == 1 and grids[0].info.width == 4
    assert len(poses) == 1 and poses[0].pose.position.x == 1.0
    kinds = dict(node.rejected)
    assert kinds[("/probe/map", "size mismatch")] == 3  # short data twice, width x height once
    assert kinds[("/probe/map", "illegal value")] == 1
    assert kinds[("/probe/pose", "non-finite pose")] == 1
    err = capfd.readouterr().err
    assert err.count("rejected a sample on /probe/map: size mismatch: width x height = 4 x 3 = 12 but data") == 1
    # logged once per kind, counted every time
    assert "[guarded]" in err and "rejected a sample on /probe/pose: non-finite pose" in err
    node.close()


def test_every_participant_is_made_by_the_loopback_factory():
    """Static check: only dmarl_msgs_py/dds.py constructs DomainParticipant or Domain."""
    offenders = []
    for path in (ROOT / "src").rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                name = getattr(node.func, "id", getattr(node.func, "attr", ""))
                if name in ("DomainParticipant", "Domain") and path.name != "dds.py":
                    offenders.append(f"{path}:{node.lineno}")
    assert offenders == []


def test_default_range_is_loopback_and_wider_only_when_asked(monkeypatch, domain):
    monkeypatch.delenv("ROS_AUTOMATIC_DISCOVERY_RANGE", raising=False)
    assert dds.discovery_range_from_env() == "localhost"
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    assert dds.discovery_range_from_env() == "subnet"  # parsed only: tests never create a wider participant
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "everywhere")
    with pytest.raises(ValueError, match="LOCALHOST or SUBNET, got 'EVERYWHERE'"):
        dds.discovery_range_from_env()
    monkeypatch.delenv("ROS_AUTOMATIC_DISCOVERY_RANGE")
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    node = Node("probe")
    assert dds.configured_range(domain) == "localhost"
    assert "<NetworkInterface name=\"lo\"/>" in dds.LOOPBACK_XML and "<AllowMulticast>false" in dds.LOOPBACK_XML
    assert "<Peer address=\"127.0.0.1\"/>" in dds.LOOPBACK_XML
    node.close()
    monkeypatch.setenv("ROS_DOMAIN_ID", "abc")
    with pytest.raises(ValueError, match="ROS_DOMAIN_ID must be an integer"):
        dds.domain_id_from_env()


def test_timers_fire_and_shutdown_stops_spin(domain):
    node = Node("ticker", domain_id=domain)
    ticks = []
    node.create_timer(0.02, lambda: ticks.append(time.monotonic()))
    node.create_timer(0.25, lambda: node.shutdown("done"))
    start = time.monotonic()
    node.spin(timeout_s=5)
    assert node.stopping and time.monotonic() - start < 1.0
    assert 8 <= len(ticks) <= 14
    node.close()


def test_sigterm_stops_a_spinning_node_cleanly(domain, tmp_path):
    script = tmp_path / "spinner.py"
    script.write_text(
        "import sys\nfrom dmarl_msgs_py.node import Node\n"
        f"n = Node('spinner', domain_id={domain})\nn.install_signal_handlers()\nprint('up', flush=True)\n"
        "n.spin()\nprint('clean exit', flush=True)\n"
    )
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "up"
    proc.terminate()
    out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0 and "clean exit" in out and "shutting down: SIGTERM" in err



def test_bench_dds_keys(tmp_path):
    out = tmp_path / "dds.json"
    r = subprocess.run([sys.executable, "-m", "dmarl_tools.cli", "bench", "dds", "--seconds", "0.3", "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    import json

    data = json.loads(out.read_text())
    assert {"codec_us", "standard_codec_us", "codec_speedup", "msgs_per_s_50", "msgs_per_s_200"} <= set(data)
    for size in ("50x50", "200x200"):
        detail = data["detail"][size]
        # the subscriber process cannot count more maps than the publisher sent, and it counted some
        assert 0 < detail["received"] <= detail["sent"]
        speedup = data["standard_codec_us"][size] / data["codec_us"][size]
        assert data["codec_speedup"][size] == pytest.approx(speedup, rel=0.05, abs=0.1) and speedup > 1
    assert data["msgs_per_s_50"] == round(data["detail"]["50x50"]["received_per_s"])
