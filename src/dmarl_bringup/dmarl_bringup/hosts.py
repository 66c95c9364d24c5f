"""One network host per robot, built inside this machine: a network namespace per robot and one for the simulator
(with the recorder and the launcher's own node), each joined by a veth pair to one bridge of the run's own.

```
 dmarl-<pid>-sim  eth0 198.18.0.1 ─┐
 dmarl-<pid>-a0   eth0 198.18.0.10 ─┤  br0 in dmarl-<pid>-net (ports sim, a0, a1, ...)
 dmarl-<pid>-a1   eth0 198.18.0.11 ─┘
```

The bridge lives in a namespace of its own, so the machine's own namespace gets no interface, address or rule:
its interfaces never see a packet of the run. Addresses are from 198.18.0.0/15 (the range set aside for network
tests) and exist only inside the run's namespaces. Each run is named by its launcher's PID, and the launcher holds
a lock (`RUN_LOCKS`/<pid>.lock, flock) while its hosts exist; the kernel drops the lock when the launcher dies,
however it dies, so `remove_stale` removes exactly what dead launchers left (every namespace, with the processes
still inside), whatever program the launcher was and whoever has its PID now.

The radio range is enforced in each robot's namespace by an nftables table (`radio_ruleset`): user data from
another robot's address passes only while that robot is in range (`in_range`, updated by `Radio.apply`).
Discovery traffic always passes: RTPS puts discovery on the even ports of its port mapping and user data (every
topic's samples, and their acknowledgements) on the odd ones, so the rules gate exactly what topics carry.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from dmarl_msgs_py import ros

PREFIX = "dmarl"
SIM = "sim"
SWITCH = "net"
BRIDGE = "br0"
HOST_IF = "eth0"
NETWORK = "198.18.0"  # /24 inside the run's namespaces only
PREFIX_LEN = 24
SIM_ADDRESS = f"{NETWORK}.1"
RADIO_TABLE = "dmarl_radio"
NAMESPACE_RE = re.compile(rf"^{PREFIX}-(\d+)-([a-z0-9]+)$")
_TOOL_ENV = ros.loopback_environment()  # ip and nft are no DDS processes, but every child gets the project's rules


class HostsError(RuntimeError):
    """The hosts could not be built or removed; the message says which command failed and why."""


def robot_role(k: int) -> str:
    return f"a{k}"


def robot_address(k: int) -> str:
    return f"{NETWORK}.{10 + k}"


@dataclass(frozen=True)
class Host:
    """One host of a run: its namespace, its address on the bridge and its port on the bridge (its radio link)."""

    role: str  # "sim" or "a<k>"
    netns: str
    address: str

    @property
    def port(self) -> str:
        return self.role


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    try:
        r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30, env=_TOOL_ENV)
    except FileNotFoundError:
        raise HostsError("`ip` (iproute2) is not installed: scripts/setup.sh installs it") from None
    if check and r.returncode != 0:
        raise HostsError(f"`ip {' '.join(args)}` failed: {r.stderr.strip() or r.stdout.strip()}")
    return r


def namespaces() -> list[str]:
    """The network namespaces of this machine (names under /run/netns)."""
    out = _ip("netns", "list").stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


RUN_LOCKS = Path("/run/dmarl-hosts")  # root's runtime folder: building hosts needs root anyway


def launcher_alive(run_id: int) -> bool:
    """Whether the process that built run `run_id` still holds its lock (a dead one's lock is free or gone)."""
    try:
        fd = os.open(RUN_LOCKS / f"{run_id}.lock", os.O_RDWR)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)
    return False


def remove_namespaces(names: Iterable[str]) -> None:
    """Kill every process inside each namespace, then delete it (its veth ends and rules go with it)."""
    me = os.getpid()
    for name in names:
        pids = [int(p) for p in _ip("netns", "pids", name, check=False).stdout.split() if p.isdigit()]
        for pid in pids:
            if pid != me:
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        _ip("netns", "delete", name, check=False)


def remove_stale(report: Callable[[str], None] = lambda _line: None) -> list[str]:
    """Remove the namespaces of runs whose launcher is gone (a SIGKILLed `dmarl launch --hosts`); their names."""
    stale = [n for n in namespaces() if (m := NAMESPACE_RE.match(n)) and not launcher_alive(int(m.group(1)))]
    if stale:
        report(f"removing what a stopped run left: namespaces {', '.join(stale)} and the processes inside")
        remove_namespaces(stale)
        for run_id in {m.group(1) for n in stale if (m := NAMESPACE_RE.match(n))}:
            (RUN_LOCKS / f"{run_id}.lock").unlink(missing_ok=True)
    return stale


def check_tools() -> None:
    """Root, `ip` and `nft`: what building hosts needs, each named when missing."""
    import shutil

    if os.geteuid() != 0:
        raise HostsError("--hosts builds network namespaces, which needs root (run it as root or with sudo)")
    for tool, package in (("ip", "iproute2"), ("nft", "nftables")):
        if shutil.which(tool) is None:
            raise HostsError(f"--hosts needs `{tool}`: apt-get install {package} (scripts/setup.sh does)")


class HostNetwork:
    """The namespaces, links and bridge of one run (`create`), removed by `remove` (idempotent)."""

    def __init__(self, num_agents: int, run_id: int | None = None):
        self.run_id = os.getpid() if run_id is None else run_id
        self.run = f"{PREFIX}-{self.run_id}"
        self.switch = f"{self.run}-{SWITCH}"
        self.hosts = {SIM: Host(SIM, f"{self.run}-{SIM}", SIM_ADDRESS)}
        for k in range(num_agents):
            role = robot_role(k)
            self.hosts[role] = Host(role, f"{self.run}-{role}", robot_address(k))
        self.created: list[str] = []
        self._lock: int | None = None  # the flock held while the run's namespaces exist

    def robots(self) -> list[Host]:
        return [h for role, h in self.hosts.items() if role != SIM]

    def create(self) -> HostNetwork:
        """Build the bridge and every host; on a failure what was built is removed and the failure named."""
        RUN_LOCKS.mkdir(parents=True, exist_ok=True)
        self._lock = os.open(RUN_LOCKS / f"{self.run_id}.lock", os.O_RDWR | os.O_CREAT, 0o600)  # not inherited
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self._lock)
            self._lock = None
            raise HostsError(f"run {self.run} exists and its launcher is alive: one run per process") from None
        try:
            self._add_netns(self.switch)
            sw = ["-n", self.switch]
            _ip(*sw, "link", "set", "lo", "up")
            _ip(*sw, "link", "add", BRIDGE, "type", "bridge", "mcast_snooping", "0")  # discovery multicast floods
            _ip(*sw, "link", "set", BRIDGE, "up")
            for host in self.hosts.values():
                self._add_netns(host.netns)
                # both ends are made in their namespaces: the machine's own namespace never holds one
                _ip("link", "add", HOST_IF, "netns", host.netns, "type", "veth", "peer", "name", host.port,
                    "netns", self.switch)
                _ip(*sw, "link", "set", host.port, "master", BRIDGE, "up")
                hn = ["-n", host.netns]
                _ip(*hn, "link", "set", "lo", "up")
                _ip(*hn, "addr", "add", f"{host.address}/{PREFIX_LEN}", "dev", HOST_IF)
                _ip(*hn, "link", "set", HOST_IF, "up")
                _ip(*hn, "route", "add", "224.0.0.0/4", "dev", HOST_IF)  # DDS discovery's multicast leaves here
        except BaseException:
            self.remove()
            raise
        return self

    def _add_netns(self, name: str) -> None:
        _ip("netns", "add", name)
        self.created.append(name)
        # IPv4 only: DDS uses no IPv6, and a link's own IPv6 chatter would only blur what the guards count
        for conf in ("all", "default"):
            _ip("netns", "exec", name, "sh", "-c", f"echo 1 > /proc/sys/net/ipv6/conf/{conf}/disable_ipv6")

    def remove(self) -> None:
        remove_namespaces(reversed(self.created))
        self.created = []
        if self._lock is not None:  # the namespaces are gone: the lock goes last
            (RUN_LOCKS / f"{self.run_id}.lock").unlink(missing_ok=True)
            os.close(self._lock)
            self._lock = None

    def exec_prefix(self, role: str) -> list[str]:
        """The command prefix that runs a program on host `role`."""
        return ["ip", "netns", "exec", self.hosts[role].netns]

    def port_counters(self) -> dict[str, dict[str, int]]:
        """{role: bytes and packets the bridge port carried}, from the switch namespace's counters."""
        links = json.loads(_ip("-n", self.switch, "-j", "-s", "link", "show").stdout)
        by_port = {link["ifname"]: link["stats64"] for link in links}
        return {role: {"rx_bytes": by_port[h.port]["rx"]["bytes"], "tx_bytes": by_port[h.port]["tx"]["bytes"],
                       "rx_packets": by_port[h.port]["rx"]["packets"], "tx_packets": by_port[h.port]["tx"]["packets"]}
                for role, h in self.hosts.items() if h.port in by_port}

    def describe(self) -> dict:
        """What hosts.json says: each host's namespace, address and bridge port, and how to cut a link."""
        return {"switch": self.switch, "bridge": BRIDGE, "network": f"{NETWORK}.0/{PREFIX_LEN}",
                "hosts": {role: {"netns": h.netns, "address": h.address, "port": h.port,
                                 "netns_id": _netns_id(h.netns)} for role, h in self.hosts.items()},
                "cut_a_link": f"ip -n {self.switch} link set <port> down"}


def _netns_id(name: str) -> str:
    """How /proc/PID/ns/net names the namespace `name` ("net:[inode]"), or "" once it is gone."""
    try:
        return f"net:[{os.stat(f'/run/netns/{name}').st_ino}]"
    except OSError:
        return ""


def machine_counters() -> dict[str, int]:
    """This namespace's UDP datagrams and interface bytes (loopback apart from the others), read from /proc.

    RTPS travels over UDP, so the UDP counters are what a leak of the run's DDS traffic would raise; the byte
    counters also count whatever else the machine carries meanwhile (another program's TCP on loopback)."""
    counts = {"rx_bytes": 0, "tx_bytes": 0, "loopback_rx_bytes": 0, "loopback_tx_bytes": 0}
    for line in Path("/proc/thread-self/net/dev").read_text().splitlines()[2:]:
        name, rest = line.split(":", 1)
        fields = rest.split()
        prefix = "loopback_" if name.strip() == "lo" else ""
        counts[prefix + "rx_bytes"] += int(fields[0])
        counts[prefix + "tx_bytes"] += int(fields[8])
    snmp = Path("/proc/thread-self/net/snmp").read_text().splitlines()
    udp = [line.split() for line in snmp if line.startswith("Udp:")]
    values = dict(zip(udp[0][1:], (int(v) for v in udp[1][1:]), strict=True))
    return {**counts, "udp_in": values["InDatagrams"], "udp_out": values["OutDatagrams"]}


def radio_ruleset(others: list[str], in_range: list[str]) -> str:
    """The nftables table of one robot's host: user data from `others` (the other robots' addresses) is dropped
    unless the sender is `in_range`; discovery (even RTPS ports) and the simulator's traffic always pass."""
    def elements(addrs: list[str]) -> str:
        return f" elements = {{ {', '.join(addrs)} }};" if addrs else ""

    return (f"table inet {RADIO_TABLE} {{\n"
            f"  set robots {{ type ipv4_addr;{elements(others)} }}\n"
            f"  set in_range {{ type ipv4_addr;{elements(in_range)} }}\n"
            "  chain input {\n"
            "    type filter hook input priority filter; policy accept;\n"
            "    ip saddr @robots ip saddr != @in_range udp dport & 1 == 1 counter drop\n"
            "  }\n"
            "}\n")


def range_update(in_range: list[str]) -> str:
    """One atomic nft transaction: the robot's `in_range` set replaced by these addresses."""
    add = f"add element inet {RADIO_TABLE} in_range {{ {', '.join(in_range)} }}\n" if in_range else ""
    return f"flush set inet {RADIO_TABLE} in_range\n{add}"


def _nft(netns: str, *args: str, script: str | None = None) -> str:
    """`nft ARGS` inside namespace `netns` (`-f -` reads `script`); its output, or HostsError naming the failure."""
    try:
        r = subprocess.run(["ip", "netns", "exec", netns, "nft", *args], input=script, capture_output=True,
                           text=True, timeout=30, env=_TOOL_ENV)
    except FileNotFoundError:
        raise HostsError("`nft` (nftables) is not installed: scripts/setup.sh installs it") from None
    if r.returncode != 0:
        raise HostsError(f"nft in {netns} failed: {r.stderr.strip()}")
    return r.stdout


class RadioChannel:
    """The simulator's private line to the radio (`dmarl_msgs_py.radio_channel`): a socket pair whose `sim_end` the
    simulator's process inherits; a thread puts each change of the links in force and answers when it is. No topic
    carries the links, so no one else on the network can cut or open them."""

    def __init__(self, radio: Radio, num_agents: int):
        import socket

        self.radio, self.num_agents = radio, num_agents
        self.end, self.sim_end = socket.socketpair()
        self.refused = 0  # lines that were not the simulator's links
        self._thread = threading.Thread(target=self._serve, name="radio-channel", daemon=True)

    def start(self) -> None:
        self.sim_end.close()  # the simulator's process holds its own copy now
        self._thread.start()

    def _serve(self) -> None:
        from dmarl_msgs_py import radio_channel

        reader = radio_channel.LineReader(self.end)
        while True:
            try:
                lines = reader.read()
            except (OSError, ValueError):
                return
            if lines is None:
                return  # the simulator ended
            for line in lines:
                try:
                    step, pairs = radio_channel.parse_links_line(line, self.num_agents)
                except ValueError:
                    self.refused += 1
                    continue
                self.radio.apply(pairs)
                try:
                    self.end.sendall(radio_channel.applied_line(step))
                except OSError:
                    return

    def close(self) -> None:
        import socket

        try:
            self.end.shutdown(socket.SHUT_RDWR)  # wakes the thread if the simulator's end is still open
        except OSError:
            pass
        self.end.close()
        if self._thread.is_alive():
            self._thread.join(timeout=5)


class Radio:
    """The radio range in force on the network: which robots' user data reaches which (`apply`)."""

    def __init__(self, network: HostNetwork, addresses: list[str] | None = None):
        """`addresses`: the robots' addresses the rules match (their overlay's, `overlay.Overlay`); default: their
        bridge addresses."""
        self.network = network
        self.robots = network.robots()
        self.in_range: dict[int, frozenset[int]] = {}
        self.pool = ThreadPoolExecutor(max(1, len(self.robots)))
        self.apply_s: list[float] = []  # seconds each change took to be in force on every host
        self.addresses = addrs = addresses or [h.address for h in self.robots]
        for k, host in enumerate(self.robots):
            _nft(host.netns, "-f", "-", script=radio_ruleset([a for j, a in enumerate(addrs) if j != k], []))
            self.in_range[k] = frozenset()

    def apply(self, pairs: Iterable[tuple[int, int]]) -> None:
        """Put in force the direct links `pairs` (i < j, within r_c): every robot whose set changed is updated,
        all at once; returns once every rule is in place."""
        start = time.monotonic()
        wanted: dict[int, set[int]] = {k: set() for k in range(len(self.robots))}
        for i, j in pairs:
            wanted[i].add(j)
            wanted[j].add(i)
        changed = {k: frozenset(v) for k, v in wanted.items() if frozenset(v) != self.in_range[k]}
        jobs = [self.pool.submit(_nft, self.robots[k].netns, "-f", "-",
                                 script=range_update([self.addresses[j] for j in sorted(v)]))
                for k, v in changed.items()]
        for job in jobs:
            job.result()
        self.in_range.update(changed)
        self.apply_s.append(time.monotonic() - start)

    def dropped(self) -> dict[str, int]:
        """{robot role: packets of user data its host dropped from robots out of range}."""
        out = {}
        for host in self.robots:
            try:
                table = json.loads(_nft(host.netns, "-j", "list", "table", "inet", RADIO_TABLE))["nftables"]
            except HostsError:  # a host already gone: nothing to count, and the run's record is still written
                table = []
            out[host.role] = sum(expr.get("counter", {}).get("packets", 0)
                                 for item in table for expr in item.get("rule", {}).get("expr", []))
        return out

    def close(self) -> None:
        self.pool.shutdown(wait=True)
