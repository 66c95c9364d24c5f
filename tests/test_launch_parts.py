"""Parts of a deployment without a launch: the lossy radio of an agent, the domains a run claims, what counts as
a disturbed run, the radio's link messages."""

import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "case4"


@pytest.mark.ros
def test_lossy_radio_drops_the_stated_share_of_received_maps():
    from rclpy.serialization import serialize_message
    from ros_agents import agent_node, close

    from dmarl_msgs_py.grid import grid_to_msg, stamp_of

    with pytest.raises(ValueError, match="--drop-rate must be in"):
        agent_node(0, drop_rate=1.5)
    node = agent_node(0, drop_rate=0.3)
    node.sim_step = 5  # the simulator is at step 5 (its status said so)
    lost = 0
    for rnd in range(3):  # the relay rounds of one step; each map arrives from 400 "senders"
        msg = serialize_message(grid_to_msg(np.zeros((50, 50), np.int8), 0.5, stamp_of(5, rnd)))
        for sender in range(400):
            node._on_map(sender, msg)
        lost += sum(dropped for _grid, dropped in node.inbox[(5, rnd)].values())
    assert 300 <= lost <= 420  # 30 % of 1200
    first = node.inbox[(5, 0)][7]
    node._on_map(7, serialize_message(grid_to_msg(np.ones((50, 50), np.int8), 0.5, stamp_of(5, 0))))
    node._on_map(7, serialize_message(grid_to_msg(np.zeros((50, 50), np.int8), 0.5, stamp_of(5, 0))))
    assert node.inbox[(5, 0)][7] is first  # a second map for a step and round never replaces the first
    assert node.conflicting == {"global_map": 1}  # the different one is counted (the same one again is not)
    close(node)
    r = subprocess.run([sys.executable, "-m", "dmarl_tools.cli", "launch", "--policy", str(MODEL), "--drop-rate", "2"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "--drop-rate must be in [0, 1), got 2.0" in r.stderr


def test_run_domains_keep_every_dds_port_below_the_ephemeral_range():
    """RTPS ports (the spec's defaults, as Fast DDS uses them): 7400 + 250 x domain + offsets up to 11 + 2 x the
    participant index. For every id the launcher claims, 50 participants on one host (a team of 48 robots, the
    simulator and the launcher) stay below 32768."""
    from dmarl_msgs_py import ros

    ephemeral_start = int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    assert ephemeral_start >= 32768  # the machine's own range agrees with the one the ids were chosen for
    highest = max(7400 + 250 * d + 11 + 2 * 49 for d in ros.RUN_DOMAINS)
    assert highest < 32768 and 0 not in ros.RUN_DOMAINS


def test_a_domain_held_by_another_ros_tool_is_never_handed_out():
    """A process that holds an id with ROS 2's domain_coordinator, as launch_testing does: our claims skip it."""
    from dmarl_msgs_py import ros

    holder = subprocess.Popen([sys.executable, "-c", "import sys\nfrom domain_coordinator import domain_id\n"
                               "with domain_id() as d:\n    print(d, flush=True)\n    sys.stdin.read()"],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        held = int(holder.stdout.readline())
        claims = []
        try:
            while True:
                claims.append(ros.claim_run_domain(range(held, 101)))
        except RuntimeError as exc:
            assert "is held by a running launch or test" in str(exc)
        assert held not in [c.domain for c in claims]
        assert claims or held == 100  # every id above the held one could be claimed by this process
        for c in claims:
            c.release()
    finally:
        holder.stdin.close()
        holder.wait(timeout=10)
    with pytest.raises(ValueError, match="outside 1..100"):
        ros.claim_run_domain(range(150, 160))


def test_a_run_is_disturbed_by_anything_it_rejected_missed_or_lost():
    from dmarl_bringup.report import disturbances

    clean = {"deployed": {"rejected": {}, "missing_actions": [], "absent_steps": {}, "stale_actions": 0,
                          "crowded_action_topics": {}}, "launch": {"died": {}}}
    agents = {k: {"agent": k, "rejected": {}} for k in range(4)}
    assert disturbances(clean, agents) == {}
    late = {**clean, "deployed": {**clean["deployed"], "missing_actions": [{"agent": 2, "step": 9}],
                                  "absent_steps": {"2": [[9, 9]]}}}
    assert disturbances(late, agents) == {"missing_actions": 1, "absent_steps": {"2": [[9, 9]]}}
    agents[1]["rejected"] = {"/agent_1/local_map: wrong size": 3}
    assert disturbances(clean, agents) == {"agents_rejected": {"1": {"/agent_1/local_map: wrong size": 3}}}
    agents[1]["rejected"], agents[2]["conflicting"] = {}, {"pose": 2}
    steered = {**clean, "deployed": {**clean["deployed"], "conflicting_actions": {"0": 1}}}
    assert disturbances(steered, agents) == {"conflicting_actions": {"0": 1}, "agents_conflicting": {"2": {"pose": 2}}}
    slow_radio = {**clean, "exchanges": {"timeouts": 2}}
    agents[2]["conflicting"] = {}
    assert disturbances(slow_radio, agents) == {"exchange_timeouts": 2}  # partners' maps merged late or never
    agents[3]["exchanges"] = {"received": 5, "out_of_range": 2}
    assert disturbances(clean, agents) == {}  # on one machine every agent hears every map, and drops these
    on_hosts = {**clean, "hosts": {"dropped": {"rate_limited": {}}}}
    assert disturbances(on_hosts, agents) == {"out_of_range_maps": {"3": 2}}  # the network carries none of them


def test_radio_links_round_trip_and_bad_ones_are_named():
    import socket

    import pytest

    from dmarl_bringup.hosts import radio_ruleset, range_update
    from dmarl_msgs_py import radio_channel as rc

    assert rc.parse_links_line(rc.links_line(7, [(0, 2), (1, 3)]), 4) == (7, [(0, 2), (1, 3)])
    assert rc.parse_links_line(rc.links_line(0, []), 4) == (0, [])
    assert rc.parse_applied_line(rc.applied_line(9)) == 9
    for bad in ([(2, 1)], [(0, 4)], [(0, 1), (0, 1)]):
        with pytest.raises(ValueError, match="bad links"):
            rc.parse_links_line(rc.links_line(1, bad), 4)
    a, b = socket.socketpair()  # lines arrive whole, however the bytes are cut
    reader = rc.LineReader(b)
    data = rc.links_line(3, [(0, 1)]) + rc.applied_line(3)
    a.sendall(data[:10])
    assert reader.read() == []
    a.sendall(data[10:])
    assert reader.read() == [data.split(b"\n")[0], data.split(b"\n")[1]]
    a.close()
    assert reader.read() is None
    rules = radio_ruleset(["198.18.0.11", "198.18.0.12"], [])
    # user data (odd RTPS ports) from another robot out of range is dropped; discovery and the simulator pass
    assert "ip saddr @robots ip saddr != @in_range udp dport & 1 == 1 counter drop" in rules
    assert "elements = { 198.18.0.11, 198.18.0.12 }" in rules
    assert range_update([]) == "flush set inet dmarl_radio in_range\n"
    assert "add element inet dmarl_radio in_range { 198.18.0.12 }" in range_update(["198.18.0.12"])


def test_the_overlay_names_a_missing_wireguard_tool(monkeypatch, tmp_path):
    from dmarl_bringup import overlay
    from dmarl_bringup.hosts import HostsError

    monkeypatch.setenv("PATH", str(tmp_path))  # neither wireguard-go nor wg
    with pytest.raises(HostsError, match=r"needs `wireguard-go`: apt-get install wireguard-go"):
        overlay.check_tools()
    (tmp_path / "wireguard-go").write_text("#!/bin/sh\n")
    (tmp_path / "wireguard-go").chmod(0o755)
    with pytest.raises(HostsError, match=r"needs `wg`: apt-get install wireguard-tools"):
        overlay.check_tools()


def nft_ok(rules: str) -> bool:
    """The ruleset as the kernel checks it (`nft -c`: parsed and checked, not applied), where nft may run."""
    import shutil

    if not shutil.which("nft") or subprocess.run(["nft", "list", "tables"], capture_output=True).returncode != 0:
        return True  # no nft here: the rules' text is checked above
    checked = subprocess.run(["nft", "-c", "-f", "-"], input=rules, capture_output=True, text=True)
    assert checked.returncode == 0, checked.stderr
    return True


def test_the_overlay_guard_and_dds_profile_are_what_nft_and_an_xml_reader_take():
    import xml.etree.ElementTree as ET

    from dmarl_bringup import overlay
    from dmarl_msgs_py import ros

    peers = {"sim": "198.18.0.1", "a1": "198.18.0.11"}
    rates = overlay.peer_rates(peers, cells=50 * 50)
    assert rates == {"sim": 2_500_000, "a1": 1_250_000}
    assert overlay.peer_rates(["a0"], cells=10 * 10) == {"a0": overlay.FLOOR_RATE}
    rules = overlay.guard_ruleset(peers, rates, "wg1a0", overlay.max_sample_bytes(50 * 50))
    assert 'ip saddr 198.18.0.11 udp dport 51820 limit rate over 1250000 bytes/second' in rules
    assert overlay.max_sample_bytes(50 * 50) == 128 * 1024 and overlay.max_sample_bytes(300 * 300) == 256 * 1024
    assert 'iifname "wg1a0" ip frag-off & 0x3fff != 0 update @oversized' in rules  # no node sends an IP fragment
    # a DATA_FRAG after an INFO_TS, little-endian, claiming 128 KiB or more: its third byte >= 2 (or its top != 0)
    assert ("@th,64,32 0x52545053 @th,224,8 9 @th,320,8 22 @th,328,8 & 0x01 0x01 @th,592,8 >= 2 update @oversized"
            in rules)
    huge = overlay.guard_ruleset(peers, rates, "wg1a0", 64 * 2 ** 20)  # 64 MiB: on the top byte alone
    assert "@th,600,8 >= 4 update" in huge and nft_ok(huge)
    assert nft_ok(rules)
    profile = overlay.fastdds_profile(ros.FASTDDS_PROFILE_FILE.read_text(), "198.19.0.11",
                                      ["198.19.0.1", "198.19.0.11"])
    root = ET.fromstring(profile)
    for element in root.iter():  # the profile's namespace off every tag
        element.tag = element.tag.rsplit("}", 1)[-1]
    assert [a.text for a in root.iterfind(".//interfaceWhiteList/address")] == ["198.19.0.11"]
    assert [a.text for a in root.iterfind(".//initialPeersList/locator/udpv4/address")] == [
        "198.19.0.1", "198.19.0.11"]
    assert root.find(".//useBuiltinTransports").text == "false"
    assert int(root.find(".//maxMessageSize").text) + 28 == overlay.WIREGUARD_MTU  # one datagram, one packet


def test_a_silent_process_without_the_stack_handler_is_described_and_ended(tmp_path):
    """`where_stuck` on a process that never registered faulthandler (an agent still importing): its CPU time and
    state, and that no stack came; SIGUSR1 ends it, as the launcher's stop would."""
    from dmarl_bringup.processes import where_stuck

    log = tmp_path / "silent.log"
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"], stdout=open(log, "wb"),
                            stderr=subprocess.STDOUT)
    time.sleep(0.5)
    text = where_stuck(proc, log, wait=0.5)
    assert re.fullmatch(r"[\d.]+ CPU-s in \d+ s, sleeping \(.+\); no stack dumped \(it had not reached its main\)",
                        text), text
    assert proc.wait(timeout=10) == -signal.SIGUSR1
    assert where_stuck(proc, log) == "gone before it could be asked"


def test_a_failed_start_names_what_each_missing_agent_was_doing(tmp_path):
    """The simulator's start-up failure names agents; the launcher's error adds what each one was doing (exited
    on its own, as the launcher saw it, or still running) and the end of its own log."""
    from dmarl_bringup.report import _named_agents

    sim_log = tmp_path / "sim.log"
    sim_log.write_text("[sim] waiting\nTimeoutError: within 60 s: agents [1] never started (nothing publishes "
                       "their action topic); agents [2] run but did not report ready\n")
    plan = {"sim": ([], sim_log, None, {})}
    for k in range(3):
        plan[f"agent_{k}"] = ([], tmp_path / f"agent_{k}.log", None, {})
        (tmp_path / f"agent_{k}.log").write_text(f"[agent_{k}] started\n[agent_{k}] agent {k} loading the model\n")
    text = _named_agents(plan, {"agent_1": 4})
    assert "; agent_1 had exited with code 4: [agent_1] started | [agent_1] agent 1 loading the model" in text, text
    assert "; agent_2 was still running: [agent_2] started | [agent_2] agent 2 loading the model" in text, text
    assert "agent_0" not in text  # not named by the simulator
    assert _named_agents({"sim": ([], tmp_path / "none.log", None, {})}, {}) == ""  # no log: nothing to add
