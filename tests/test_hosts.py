"""`dmarl launch --hosts`: every node on a network host of its own (a network namespace per robot and one for the
simulator, on a bridge of the run's own), DDS over a WireGuard overlay between them, the radio range enforced by
nftables rules in each robot's namespace.

These tests build network namespaces, which needs root, `ip`, `nft`, `wireguard-go` and `wg` (scripts/setup.sh
installs them); where one is missing they fail and say so: they are never skipped."""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from ros_domains import fresh_domain

from dmarl_agent.policy import load_policy
from dmarl_bringup import hosts, overlay
from dmarl_bringup.launch import LaunchRequest, launch
from dmarl_msgs_py import ros
from dmarl_sim.evaluation import evaluate
from dmarl_sim.testmaps import load_testset
from dmarl_tools import outsider

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "case5_mates"
PRIMITIVE = ROOT / "models" / "case4"


def run_namespaces() -> list[str]:
    return [n for n in hosts.namespaces() if hosts.NAMESPACE_RE.match(n)]


def namespaces_of_run(run_id: int) -> list[str]:
    """The namespaces of the run built by process `run_id` (its PID names them): a test asserts on its own run's
    only, so another `--hosts` run alive on the machine fails none of them."""
    return [n for n in run_namespaces() if n.startswith(f"{hosts.PREFIX}-{run_id}-")]


def _outsider_during(out: Path, domain: int, sent: dict) -> None:
    """An outsider plugged into the run's bridge as soon as the launch has built it, until the run has ended: it
    floods every topic with malformed messages (a forged end of run among them) and blasts UDP at every host's DDS
    and WireGuard ports, from its own address and from robot 0's (`dmarl_tools.outsider`)."""
    while not (out / "hosts.json").exists():
        time.sleep(0.05)
    net = json.loads((out / "hosts.json").read_text())
    addresses = [h["address"] for h in net["hosts"].values()]
    with outsider.plugged_in(net["switch"], net["bridge"], domain, addresses, [net["hosts"]["a0"]["address"]]) as done:
        while not (out / "metrics.json").exists():
            time.sleep(0.1)
    sent.update(done)


@pytest.fixture(scope="module")
def hosted(tmp_path_factory):
    hosts.check_tools()  # root, ip, nft: a machine without them fails here, naming what is missing
    overlay.check_tools()  # wireguard-go, wg
    out = tmp_path_factory.mktemp("hosts")
    domain, sent = fresh_domain(), {}
    attack = threading.Thread(target=_outsider_during, args=(out, domain, sent))
    attack.start()
    try:
        metrics = launch(LaunchRequest(MODEL, out, test_map=0, domain=domain, progress=False, exchange_timeout=3.0,
                                       hosts=True))
    finally:
        attack.join(timeout=60)
    return out, metrics, sent


def test_a_run_across_hosts_equals_eval_step_for_step(hosted):
    """... with an outsider on the bridge all along: the run alone (eval) step for step, and clean."""
    out, metrics, _ = hosted
    policy = load_policy(MODEL)
    ref = evaluate(policy, policy.cfg, load_testset(limit=1))
    np.testing.assert_array_equal(np.array(metrics["trajectories_yx"]), ref["_recorded"]["trajectories"])
    assert metrics["per_map"][0] == ref["per_map"][0]  # n_steps, coverage, Jaccard, IG, collisions
    np.testing.assert_array_equal(np.array(metrics["global_maps"]), ref["_recorded"]["global_maps"])
    assert metrics["disturbed"] == {} and metrics["exchanges"]["timeouts"] == 0
    assert metrics["exchanges"]["received"] > 0  # maps did travel between the robots' hosts
    for k in range(4):  # each robot's own result, written on its host and gathered
        mine = json.loads((out / "hosts" / f"a{k}" / f"agent_{k}.json").read_text())
        assert mine == json.loads((out / f"agent_{k}.json").read_text())
        np.testing.assert_array_equal(np.array(mine["global_map"]), np.array(metrics["global_maps"][k]))


def test_every_node_ran_in_its_own_namespace_from_its_own_folder(hosted):
    out, metrics, _ = hosted
    h = metrics["hosts"]
    own = os.readlink("/proc/self/ns/net")
    where = h["process_netns"]
    assert where["sim"] == h["hosts"]["sim"]["netns_id"] != own
    for k in range(4):
        assert where[f"agent_{k}"] == h["hosts"][f"a{k}"]["netns_id"] != own
    assert len(set(where.values())) == 5
    for k in range(4):
        folder = out / "hosts" / f"a{k}"
        params = (folder / "params.yaml").read_text()  # its own section only, pointing into its own folder
        assert f"/agent_{k}/agent" in params and "/dmarl_sim" not in params and str(folder / "model") in params
        assert (folder / "model" / "config.json").is_file() and (folder / f"agent_{k}.log").is_file()
    assert namespaces_of_run(os.getpid()) == []  # every namespace of the run (every link and rule with them) is gone


def test_the_network_not_the_agents_keeps_maps_from_out_of_range(hosted):
    _, metrics, _ = hosted
    h = metrics["hosts"]
    # the hosts dropped user data from robots out of range, so no out-of-range map ever reached an agent
    assert sum(h["radio_dropped_packets"].values()) > 0, h["radio_dropped_packets"]
    assert metrics["exchanges"]["out_of_range"] == 0
    radio = metrics["deployed"]["radio"]
    assert radio["link_changes"] == h["radio_apply_ms"]["changes"] > 1 and radio["late"] == 0
    # the run's traffic went over the bridge; the machine's own interfaces saw (next to) none of it
    own = [p for role, p in h["ports"].items() if role in h["hosts"]]  # not the outsider's port
    bridged = sum(p["rx_bytes"] for p in own)
    datagrams = sum(p["rx_packets"] for p in own)
    assert bridged > 1_000_000 and datagrams > 5_000, h["ports"]
    # RTPS is UDP, so a leak would show in the machine's UDP counters as a share of the run's datagrams. Its byte
    # counters are not checked, nor a handful of datagrams: the other half of the suite runs beside this one (in
    # CI its loopback TCP made 360 kB in one run, with 2 datagrams; the colcon test starts a few short-lived nodes)
    machine = h["machine_interfaces"]
    assert machine["udp_in"] + machine["udp_out"] < datagrams / 10, (machine, datagrams)


def test_dds_runs_on_the_overlay_only_and_an_outsider_reaches_no_node(hosted):
    out, metrics, sent = hosted
    h = metrics["hosts"]
    over = h["overlay"]["hosts"]
    # every host: an overlay address of its own and its own public key, as hosts.json says
    assert set(over) == set(h["hosts"]) and json.loads((out / "hosts.json").read_text())["overlay"] == h["overlay"]
    assert sorted(v["address"] for v in over.values()) == sorted(
        f"198.19.0.{a['address'].rsplit('.', 1)[1]}" for a in h["hosts"].values())
    keys = [v["public_key"] for v in over.values()]
    assert len(set(keys)) == len(keys) and all(len(k) == 44 and k.endswith("=") for k in keys), keys
    for role in h["hosts"]:  # DDS on the overlay address alone, its discovery peers the run's hosts
        profile = (out / "hosts" / role / "fastdds.xml").read_text()
        assert f"<interfaceWhiteList><address>{over[role]['address']}</address>" in profile
        assert all(f"<address>{v['address']}</address>" in profile for v in over.values())
    # the outsider sent a lot and every packet of it was dropped at the hosts' bridge ports, counted by source
    assert sent["flood_messages"] > 1000 and sent["blast_datagrams"] > 10_000, sent
    dropped = h["dropped"]
    assert dropped["outsiders"].get(outsider.OUTSIDER_ADDRESS, 0) > 10_000, dropped
    assert set(dropped["outsiders"]) == {outsider.OUTSIDER_ADDRESS}, dropped  # no host of the run was dropped
    assert dropped["rate_limited"] == {} and dropped["leaked"] == 0, dropped  # nothing but WireGuard left a host
    assert dropped["oversized"] == {}, dropped  # no node's datagram was IP-fragmented or claimed an oversized sample
    # the private keys and wireguard-go's sockets went with the run; no key is in the run's folder
    assert not (hosts.RUN_LOCKS / str(os.getpid())).exists()
    assert not list(overlay.SOCKETS.glob(f"wg{os.getpid()}[as]*.sock"))
    assert not [p for p in out.rglob("*") if "private" in p.name]


def test_a_robot_that_floods_is_bounded_named_and_the_team_finishes(tmp_path):
    """A compromised robot: a real peer (robot 1's host, its key) floods 10^7-cell maps on every global_map topic
    at full rate. Its traffic is cut to its rate limit at every other host; the team finishes and the run is
    reported disturbed, naming the peer."""
    overlay.check_tools()
    out, domain = tmp_path / "run", fresh_domain()
    launcher = subprocess.Popen([sys.executable, "-m", "dmarl_tools.cli", "launch", "--hosts", "--policy", str(MODEL),
                                 "--out", str(out), "--domain", str(domain)], stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
    end = time.monotonic() + 60
    sim_log = out / "hosts" / "sim" / "sim.log"
    while not (sim_log.is_file() and "running" in sim_log.read_text()):
        assert time.monotonic() < end and launcher.poll() is None, launcher.stderr.read() if launcher.poll() else ""
        time.sleep(0.1)
    net = json.loads((out / "hosts.json").read_text())
    env = {**ros.hosts_environment(domain), "FASTRTPS_DEFAULT_PROFILES_FILE": str(out / "hosts" / "a1" / "fastdds.xml")}
    flood = subprocess.Popen(["ip", "netns", "exec", net["hosts"]["a1"]["netns"], "nice", "-n", "19", sys.executable,
                              "-m", "dmarl_tools.flood", "huge", "300", "4", "0"], stdout=subprocess.PIPE, text=True,
                             env=env)
    try:
        assert flood.stdout.readline().strip() == "attacking"
        _, err = launcher.communicate(timeout=300)
    finally:
        flood.kill()
        flood.wait()
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["per_map"][0]["success"], metrics["per_map"]
    assert launcher.returncode == 6 and "rate_limited_peers" in err, err  # ExitCode.DISTURBED
    assert set(metrics["disturbed"]["rate_limited_peers"]) == {"a1"}, metrics["disturbed"]
    assert metrics["disturbed"]["rate_limited_peers"]["a1"] > 1000
    assert metrics["hosts"]["dropped"]["outsiders"] == {}
    # the 10 MB samples' fragments were refused on the overlay, before Fast DDS allocated a sample for them
    assert set(metrics["hosts"]["dropped"]["oversized"]) == {"a1"}, metrics["hosts"]["dropped"]
    assert set(metrics["disturbed"]["oversized_from_peers"]) == {"a1"}


def _follow(out: Path, domain: int, timeout: float = 120.0):
    """A status follower on the simulator's host, once the launch has built it; yields each status."""
    end = time.monotonic() + timeout
    while not (out / "hosts.json").exists():
        assert time.monotonic() < end, "the launch built no hosts"
        time.sleep(0.1)
    net = json.loads((out / "hosts.json").read_text())
    profile = out / "hosts" / "sim" / "fastdds.xml"  # the simulator's host's DDS profile: on its overlay address
    follower = subprocess.Popen(["ip", "netns", "exec", net["hosts"]["sim"]["netns"], sys.executable,
                                 str(Path(__file__).with_name("ros_peer.py")), "status"],
                                env={**ros.hosts_environment(domain), "FASTRTPS_DEFAULT_PROFILES_FILE": str(profile)},
                                stdout=subprocess.PIPE, text=True)
    return net, follower


def test_a_link_down_for_5_s_rejoins_and_a_host_that_never_returns_is_named(tmp_path):
    hosts.check_tools()
    domain = fresh_domain()
    out = tmp_path / "run"
    seen: dict = {}

    def radio_faults() -> None:
        net, follower = _follow(out, domain)
        switch = net["switch"]
        try:
            for line in follower.stdout:
                status = json.loads(line)
                step = status["step"]
                if step >= 10 and "down_at" not in seen:  # robot 1 for 5 s, robot 2 for good
                    for port in ("a1", "a2"):
                        subprocess.run(["ip", "-n", switch, "link", "set", port, "down"], check=True)
                    seen["down_at"], seen["down_t"] = step, time.monotonic()
                if "down_t" in seen and "up_at" not in seen and time.monotonic() - seen["down_t"] >= 5.0:
                    subprocess.run(["ip", "-n", switch, "link", "set", "a1", "up"], check=True)
                    seen["up_at"] = step
                if "up_at" in seen and 1 not in status.get("absent", [1]) and "back_at" not in seen:
                    seen["back_at"] = step
                if status.get("done"):
                    break
        finally:
            follower.send_signal(signal.SIGTERM)
            follower.wait(timeout=10)

    faults = threading.Thread(target=radio_faults)
    faults.start()
    metrics = launch(LaunchRequest(PRIMITIVE, out, test_map=11, domain=domain, horizon=700, progress=False,
                                   action_timeout=1.0,
                                   hosts=True))
    faults.join(timeout=30)
    assert {"down_at", "up_at", "back_at"} <= set(seen), seen
    absent = metrics["deployed"]["absent_steps"]
    # robot 1: gone while its link was down, then back and waited for again (a later late step, as any agent
    # of a busy machine may have, is not its link)
    assert seen["down_at"] <= absent["1"][0][0] and absent["1"][0][1] <= seen["back_at"], (absent, seen)
    assert metrics["per_map"][0]["n_steps"] > seen["back_at"] + 1, (absent, seen)
    log = (out / "agent_1.log").read_text()
    assert "fell behind: skipping" in log and "it is gone" not in log
    assert "agent 1 is back" in (out / "sim.log").read_text()
    # robot 2: its host never came back; named, and its files are there all the same
    assert "2" in metrics["hosts"]["unreachable"], metrics["hosts"]
    assert metrics["disturbed"]["unreachable_hosts"] == metrics["hosts"]["unreachable"]
    assert absent["2"][0][0] >= seen["down_at"]
    for k in range(4):
        assert (out / f"agent_{k}.json").is_file()
    assert (out / "metrics.json").is_file() and (out / "final.png").is_file()
    assert namespaces_of_run(os.getpid()) == []


def _start_hosts_launch(out: Path) -> subprocess.Popen:
    """`dmarl launch --hosts` as a user starts it, once its six namespaces (bridge, simulator, 4 robots) exist."""
    launcher = subprocess.Popen([sys.executable, "-m", "dmarl_tools.cli", "launch", "--hosts", "--policy", str(MODEL),
                                 "--out", str(out), "--domain", str(fresh_domain())],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    end = time.monotonic() + 60
    while len(_namespaces_of(launcher)) < 6:
        assert time.monotonic() < end and launcher.poll() is None, launcher.stderr.read() if launcher.poll() else ""
        time.sleep(0.1)
    sim_log = out / "hosts" / "sim" / "sim.log"
    while not (sim_log.is_file() and "running" in sim_log.read_text()):  # the nodes run inside
        assert time.monotonic() < end and launcher.poll() is None, launcher.stderr.read() if launcher.poll() else ""
        time.sleep(0.1)
    return launcher


def _namespaces_of(launcher: subprocess.Popen) -> list[str]:
    return namespaces_of_run(launcher.pid)


# a launcher that builds its hosts, starts a process on each and is then SIGKILLed (its PIDs, then it waits)
LEFT_BEHIND = """import subprocess, sys
from dmarl_bringup import hosts, overlay
net = hosts.HostNetwork(4).create()
overlay.Overlay(net).create()  # a wireguard-go in each namespace, its socket and the hosts' keys
inside = [subprocess.Popen([*net.exec_prefix(role), "sleep", "600"], env=hosts._TOOL_ENV) for role in net.hosts]
print(" ".join(str(p.pid) for p in inside), flush=True)
sys.stdin.read()
"""


def _running(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie has ended
    except OSError:
        return False


def test_a_killed_launchers_hosts_go_at_the_next_start_and_ctrl_c_leaves_nothing(tmp_path):
    hosts.check_tools()
    # what a SIGKILLed launcher leaves: its hosts, named by its PID (gone now), with processes still inside
    killed = subprocess.Popen([sys.executable, "-c", LEFT_BEHIND], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              text=True)
    inside = [int(pid) for pid in killed.stdout.readline().split()]
    killed.kill()
    killed.wait()
    names = namespaces_of_run(killed.pid)
    assert len(names) == 6 and all(_running(pid) for pid in inside)
    sockets = list(overlay.SOCKETS.glob(f"wg{killed.pid}[as]*.sock"))
    assert len(sockets) == 5 and (hosts.RUN_LOCKS / str(killed.pid) / "a0" / "private.key").is_file()
    # a live run's hosts stay, whatever program holds them (here this test's process, not a `dmarl` command)
    alive = hosts.HostNetwork(1).create()
    try:
        launcher = _start_hosts_launch(tmp_path / "next")  # removes what the killed one left, then builds its own
        assert not set(names) & set(run_namespaces())
        end = time.monotonic() + 10
        while any(_running(pid) for pid in inside):  # the processes inside went with them
            assert time.monotonic() < end, inside
            time.sleep(0.05)
        assert set(alive.created) <= set(run_namespaces())
        assert not any(p.exists() for p in sockets) and not (hosts.RUN_LOCKS / str(killed.pid)).exists()
        assert len(list(overlay.SOCKETS.glob(f"wg{launcher.pid}[as]*.sock"))) == 5  # the new run's own
        launcher.send_signal(signal.SIGINT)
        _, err = launcher.communicate(timeout=60)
        assert launcher.returncode == 1 and "interrupted" in err, err
        assert "removing what a stopped run left" in err and all(n in err for n in names), err
        assert f"dmarl-{os.getpid()}-" not in err
    finally:
        alive.remove()
    left = set(run_namespaces())  # none of the three runs' namespaces (another run's may be alive beside)
    assert not left & (set(names) | set(alive.created)) and not namespaces_of_run(launcher.pid), left
    assert not (hosts.RUN_LOCKS / f"{killed.pid}.lock").exists()
    # Ctrl-C: the run's wireguard-go processes went with its namespaces, their sockets and keys with them
    assert not list(overlay.SOCKETS.glob(f"wg{launcher.pid}[as]*.sock"))
    assert not (hosts.RUN_LOCKS / str(launcher.pid)).exists()
