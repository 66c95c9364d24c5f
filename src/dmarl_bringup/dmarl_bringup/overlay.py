"""The WireGuard overlay of a run's hosts (`dmarl launch --hosts`): every DDS packet between hosts travels
encrypted and authenticated, and on the bridge a host accepts nothing but WireGuard from the run's own hosts.

```
 dmarl-<pid>-a0: eth0 198.18.0.10 (bridge: WireGuard only)   wg<pid>a0 198.19.0.10 (DDS, every topic)
```

- Keys: each host makes its own key pair at start, inside its namespace (`wg genkey`), into a folder of its own
  under the run's root-only runtime folder (`RUN_LOCKS/<pid>/<role>/private.key`, folder 0700, file 0600). The
  launcher reads only the public key; the private key is never printed, logged or recorded, and is deleted with
  the run. hosts.json names each host's overlay address and public key.
- Peers: each host's WireGuard peers are exactly the run's other hosts, each allowed only its own overlay address
  (cryptokey routing: a packet that decrypts under a peer's key but claims another source is dropped).
- Guard (`guard_ruleset`, an nftables table per host): on eth0 only UDP between WireGuard ports from the run's
  hosts' bridge addresses comes in, and only WireGuard goes out; everything else arriving is dropped and counted
  by source address (`dropped`). Each peer's WireGuard traffic is bounded by a rate limit (`peer_rates`, from the
  grid's size), so a compromised robot that floods cannot take more than that from any host, and the packets over
  it are counted against that peer.
- DDS: each host's Fast DDS profile (`fastdds_profile`) puts discovery and user data on its overlay address only,
  with the run's hosts' overlay addresses as unicast discovery peers (WireGuard carries no multicast).
- Processes: wireguard-go runs inside each host's namespace, so removing the namespaces kills it (a SIGKILLed
  launcher's are removed at the next start, `remove_stale`); its control socket under /var/run/wireguard is removed
  with it.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import escape

from dmarl_msgs_py import ros

from . import hosts as hostnet

OVERLAY_NETWORK = "198.19.0"  # inside 198.18.0.0/15 as the bridge's 198.18.0.0/24; in the run's namespaces only
WIREGUARD_PORT = 51820
GUARD_TABLE = "dmarl_guard"
SOCKETS = Path("/var/run/wireguard")  # wireguard-go's control sockets (one per interface, shared by all namespaces)
# Per-peer bounds on the WireGuard bytes a host accepts from another, a second, in bytes per cell of the run's grid
# (every message that grows is a map of the grid). Measured on a quiet machine (docs/reliability.md, "The overlay's
# rate limits": case5_mates, 4 robots, test map 0, 50 x 50 cells, 37 steps/s): the busiest second of a robot to a
# peer carried 136 kB (54 B per cell), of the simulator to a robot 286 kB (114 B per cell). The bounds leave about
# 9x that (a machine three times as fast still fits), and never less than FLOOR_RATE (discovery at start).
PEER_BYTES_PER_CELL = {"robot": 500, "sim": 1000}
FLOOR_RATE = 256_000  # bytes/s
_TOOL_ENV = ros.loopback_environment()  # no DDS process, but every child gets the project's rules


def peer_rates(roles: Iterable[str], cells: int) -> dict[str, int]:
    """{role: bytes/s} the bound on what a host accepts from each of `roles` in a run on a grid of `cells` cells."""
    return {r: max(FLOOR_RATE, PEER_BYTES_PER_CELL[role_kind(r)] * cells) for r in roles}


def overlay_address(host: hostnet.Host) -> str:
    """A host's address on the overlay: its bridge address's last byte on OVERLAY_NETWORK."""
    return f"{OVERLAY_NETWORK}.{host.address.rsplit('.', 1)[1]}"


def interface_name(run_id: int, role: str) -> str:
    """The host's WireGuard interface, unique on the machine (wireguard-go's sockets share one folder)."""
    return f"wg{run_id}{role}"


def check_tools() -> None:
    """wireguard-go, wg and /dev/net/tun: what the overlay needs, each named when missing."""
    for tool, package in (("wireguard-go", "wireguard-go"), ("wg", "wireguard-tools")):
        if shutil.which(tool) is None:
            raise hostnet.HostsError(f"--hosts carries DDS over WireGuard and needs `{tool}`: apt-get install "
                                     f"{package} (scripts/setup.sh does)")
    if not Path("/dev/net/tun").exists():
        raise hostnet.HostsError("--hosts needs /dev/net/tun for wireguard-go (a userspace WireGuard): none here")


def _in(netns: str, *command: str, stdin: str | None = None) -> str:
    """COMMAND run inside namespace `netns`; its output, or HostsError naming the command and why it failed."""
    try:
        r = subprocess.run(["ip", "netns", "exec", netns, *command], input=stdin, capture_output=True, text=True,
                           timeout=30, env=_TOOL_ENV)
    except FileNotFoundError as exc:
        raise hostnet.HostsError(f"`{exc.filename}` is not installed: scripts/setup.sh installs it") from None
    if r.returncode != 0:
        raise hostnet.HostsError(f"`{command[0]}` in {netns} failed: {(r.stderr or r.stdout).strip()[-300:]}")
    return r.stdout


WIREGUARD_MTU = 1420  # wireguard-go's default, set explicitly: what DDS's datagrams are sized to
# The largest UDP payload in one overlay packet: DDS fragments its samples itself to this size, so no datagram of
# the run is ever IP-fragmented on the overlay and a host drops every IP fragment that arrives there. (A flood cut
# by a rate limit leaves partial datagrams that fill the kernel's reassembly memory for 30 s; every legitimate
# datagram of two fragments was then lost: the team stalled for 100 steps at a time.)
DDS_MAX_MESSAGE = WIREGUARD_MTU - 20 - 8
RTPS_DATA_FRAG, RTPS_INFO_DST, RTPS_INFO_TS = 0x16, 0x0E, 0x09  # submessage ids; a DATA_FRAG's sampleSize is at +32
# Where a DATA_FRAG starts in the RTPS messages Fast DDS sends, with the submessages before it: after the 20-byte
# header, an INFO_DST of 16 and an INFO_TS of 12 bytes, either, both or neither (seen on the overlay with a packet
# reader in a host's namespace). Each is matched with what precedes it, so no other field is taken for an id.
DATA_FRAG_LAYOUTS = ((20, ()), (32, ((20, RTPS_INFO_TS),)), (36, ((20, RTPS_INFO_DST),)),
                     (48, ((20, RTPS_INFO_DST), (36, RTPS_INFO_TS))))


def max_sample_bytes(cells: int) -> int:
    """The largest sample a node of a run on `cells` cells sends, with room to spare (a map is a byte a cell and
    a header; a status at most 64 KiB), in whole 64 KiB: the bound on the sampleSize a fragment may claim."""
    need = 2 * cells + 65536
    return max(2, -(-need // 65536)) * 65536


def oversized_rules(interface: str, max_sample: int) -> str:
    """nftables rules that drop, on the decrypted side (`interface`), every fragment of a sample that claims to be
    larger than `max_sample` bytes (a multiple of 64 KiB), counting its source in the set `oversized` (with the IP
    fragments the `fragments` chain drops: no node of the run sends one on the overlay). Fast DDS
    allocates a whole sample's buffer at its first fragment, so a peer with a key that floods fragments of 10 MB
    samples costs a reader 10 MB each, whatever the rate limit lets through; dropped here, none is allocated."""
    third = max_sample // 65536  # the claimed size's third byte (in the sender's byte order) from which it is over
    rules = []
    for at, before in DATA_FRAG_LAYOUTS:
        sub, size = (8 + at) * 8, (8 + at + 32) * 8  # bit offsets from the UDP header (8 bytes) to the fields
        chain = "".join(f"@th,{(8 + o) * 8},8 {sid} " for o, sid in before)
        head = (f'    iifname "{interface}" meta l4proto udp @th,64,32 0x52545053 {chain}@th,{sub},8 {RTPS_DATA_FRAG} '
                f'@th,{sub + 8},8 & 0x01')
        for endian, top, third_byte in (("0x01", size + 24, size + 16), ("0x00", size, size + 8)):
            if third <= 255:  # over 16 MiB (the top byte), or over the bound below it
                rules.append(f"{head} {endian} @th,{top},8 != 0 update @oversized {{ ip saddr }} drop\n")
                rules.append(f"{head} {endian} @th,{third_byte},8 >= {third} update @oversized {{ ip saddr }} drop\n")
            else:  # a bound of 16 MiB or more: on the top byte alone, in whole 16 MiB
                rules.append(f"{head} {endian} @th,{top},8 >= {-(-third // 256)} update @oversized {{ ip saddr }} "
                             "drop\n")
    return "".join(rules)


def guard_ruleset(peers: dict[str, str], rates: dict[str, int], interface: str = "", max_sample: int = 0) -> str:
    """The nftables table that keeps a host's bridge port to WireGuard: `peers` {role: bridge address} of the
    run's other hosts, `rates` {role: bytes/s} each one's bound. Over the bound, a peer's packets are dropped and
    counted by the peer's rule; anything else that is not WireGuard from a peer is dropped and its source counted
    in the `outsiders` sets. With `interface` (the host's WireGuard interface), fragments of samples larger than
    `max_sample` are dropped there (`oversized_rules`)."""
    limits = "".join(
        f'    iifname "{hostnet.HOST_IF}" ip saddr {addr} udp dport {WIREGUARD_PORT} '
        f'limit rate over {rates[role]} bytes/second burst {rates[role]} bytes counter drop comment "{role}"\n'
        for role, addr in peers.items())
    return (f"table inet {GUARD_TABLE} {{\n"
            f"  set peers {{ type ipv4_addr; elements = {{ {', '.join(peers.values())} }}; }}\n"
            "  set outsiders { type ipv4_addr; size 65536; flags dynamic; counter; }\n"
            "  set outsiders6 { type ipv6_addr; size 65536; flags dynamic; counter; }\n"
            "  set oversized { type ipv4_addr; size 256; flags dynamic; counter; }\n"
            "  chain input {\n"
            "    type filter hook input priority filter - 10; policy accept;\n"
            f"{limits}"
            f"{oversized_rules(interface, max_sample) if interface else ''}"
            f'    iifname "{hostnet.HOST_IF}" ip saddr @peers udp sport {WIREGUARD_PORT} udp dport {WIREGUARD_PORT} '
            "accept\n"
            f'    iifname "{hostnet.HOST_IF}" update @outsiders {{ ip saddr }} drop\n'
            f'    iifname "{hostnet.HOST_IF}" update @outsiders6 {{ ip6 saddr }} drop\n'
            f'    iifname "{hostnet.HOST_IF}" counter drop comment "other"\n'
            "  }\n"
            + (f"  chain fragments {{\n"
               "    type filter hook prerouting priority raw; policy accept;\n"
               f'    iifname "{interface}" ip frag-off & 0x3fff != 0 update @oversized {{ ip saddr }} drop\n'
               "  }\n" if interface else "") +
            "  chain output {\n"
            "    type filter hook output priority filter - 10; policy accept;\n"
            f'    oifname "{hostnet.HOST_IF}" ip daddr @peers udp sport {WIREGUARD_PORT} udp dport {WIREGUARD_PORT} '
            "accept\n"
            f'    oifname "{hostnet.HOST_IF}" counter drop comment "leaked"\n'
            "  }\n"
            "}\n")


def fastdds_profile(base: str, own: str, discovery_peers: Iterable[str]) -> str:
    """The project's Fast DDS profile (`base`) with a participant that uses UDP on address `own` alone and finds
    the run's participants by unicast at `discovery_peers` (every host's overlay address, its own included: two
    participants on one host find each other there too)."""
    peers = "".join(f"<locator><udpv4><address>{escape(a)}</address></udpv4></locator>" for a in discovery_peers)
    participant = (
        "  <transport_descriptors>\n"
        "    <transport_descriptor><transport_id>overlay</transport_id><type>UDPv4</type>\n"
        f"      <interfaceWhiteList><address>{escape(own)}</address></interfaceWhiteList>\n"
        f"      <maxMessageSize>{DDS_MAX_MESSAGE}</maxMessageSize>\n"
        "    </transport_descriptor>\n"
        "  </transport_descriptors>\n"
        '  <participant profile_name="dmarl_overlay" is_default_profile="true">\n'
        "    <rtps>\n"
        "      <userTransports><transport_id>overlay</transport_id></userTransports>\n"
        "      <useBuiltinTransports>false</useBuiltinTransports>\n"
        f"      <builtin><initialPeersList>{peers}</initialPeersList></builtin>\n"
        "    </rtps>\n"
        "  </participant>\n")
    at = base.rindex("</profiles>")
    return base[:at] + "<!-- a run on hosts: DDS on the WireGuard overlay only (dmarl_bringup.overlay) -->\n" \
        + participant + base[at:]


def role_kind(role: str) -> str:
    """"sim" for the simulator's host, "robot" for a robot's: what a peer's rate limit is sized by."""
    return "sim" if role == hostnet.SIM else "robot"


@dataclass(frozen=True)
class OverlayHost:
    role: str
    netns: str
    bridge_address: str
    address: str  # on the overlay
    interface: str


class Overlay:
    """The overlay of one run's hosts (`HostNetwork`): `create` builds it inside the namespaces, `describe` and
    `dropped` read it (from any process that may enter the namespaces, such as the station), `remove` deletes the
    keys and sockets once the namespaces (and with them every wireguard-go) are gone."""

    def __init__(self, network: hostnet.HostNetwork, cells: int = 0):
        self.cells = cells  # the run's grid: the peers' rate limits (`peer_rates`)
        self.run_id = network.run_id
        self.hosts = {role: OverlayHost(role, h.netns, h.address, overlay_address(h), interface_name(network.run_id,
                                                                                                      role))
                      for role, h in network.hosts.items()}

    def key_folder(self, role: str) -> Path:
        return hostnet.RUN_LOCKS / str(self.run_id) / role

    def create(self) -> Overlay:
        """Each host's keys, wireguard-go, address and peers, then every host's guard (the caller removes the
        namespaces on a failure, and then `remove`)."""
        check_tools()
        public = {}
        for role, h in self.hosts.items():
            folder = self.key_folder(role)
            folder.mkdir(mode=0o700, parents=True, exist_ok=True)
            os.chmod(folder.parent, 0o700)
            key = folder / "private.key"
            # made by the host, in its namespace; only the public key comes back
            public[role] = _in(h.netns, "sh", "-c", 'umask 077 && wg genkey > "$1" && wg pubkey < "$1"', "sh",
                               str(key)).strip()
            # one OS thread per wireguard-go: a run's five or more on two cores ran 0.72 x the bare bridge's steps/s
            # with Go's default (a thread per core each), 0.96 x with one (docs/experiments.md, 2026-12-22)
            _in(h.netns, "env", "WG_I_PREFER_BUGGY_USERSPACE_TO_POLISHED_KMOD=1", "GOMAXPROCS=1", "wireguard-go",
                h.interface)
            _in(h.netns, "wg", "set", h.interface, "private-key", str(key), "listen-port", str(WIREGUARD_PORT))
            _in(h.netns, "ip", "link", "set", h.interface, "mtu", str(WIREGUARD_MTU))
            _in(h.netns, "ip", "addr", "add", f"{h.address}/24", "dev", h.interface)
            _in(h.netns, "ip", "link", "set", h.interface, "up")
            _in(h.netns, "ip", "route", "replace", "224.0.0.0/4", "dev", h.interface)  # DDS's multicast: not eth0
        for role, h in self.hosts.items():
            for other, o in self.hosts.items():
                if other != role:
                    _in(h.netns, "wg", "set", h.interface, "peer", public[other], "endpoint",
                        f"{o.bridge_address}:{WIREGUARD_PORT}", "allowed-ips", f"{o.address}/32")
            peers = {other: o.bridge_address for other, o in self.hosts.items() if other != role}
            _in(h.netns, "nft", "-f", "-", stdin=guard_ruleset(peers, peer_rates(peers, self.cells), h.interface,
                                                           max_sample_bytes(self.cells)))
        return self

    def profile(self, role: str, base: str) -> str:
        """Host `role`'s Fast DDS profile (see `fastdds_profile`)."""
        return fastdds_profile(base, self.hosts[role].address, [h.address for h in self.hosts.values()])

    def addresses(self, roles: Iterable[str]) -> list[str]:
        return [self.hosts[r].address for r in roles]

    def describe(self) -> dict:
        """{role: overlay address, interface, public key}, read from each host's wireguard-go."""
        out = {}
        for role, h in self.hosts.items():
            try:
                key = _in(h.netns, "wg", "show", h.interface, "public-key").strip()
            except hostnet.HostsError:
                key = ""  # the host is gone
            out[role] = {"address": h.address, "interface": h.interface, "public_key": key,
                         "listen_port": WIREGUARD_PORT}
        return {"network": f"{OVERLAY_NETWORK}.0/24", "hosts": out}

    def dropped(self) -> dict:
        """What the hosts' guards dropped: {"outsiders": {source address: packets, over every host},
        "rate_limited": {peer role: packets over its bound, over every host}, "oversized": {peer role: fragments
        of samples over the run's bound (`oversized_rules`)}, "leaked": packets a host tried to
        send on the bridge that were not WireGuard, "other": packets with no IP source}."""
        outsiders: dict[str, int] = {}
        oversized: dict[str, int] = {}  # by overlay address
        limited: dict[str, int] = {}
        leaked = other = 0
        for h in self.hosts.values():
            try:
                table = json.loads(_in(h.netns, "nft", "-j", "list", "table", "inet", GUARD_TABLE))["nftables"]
            except hostnet.HostsError:
                continue  # a host already gone
            for item in table:
                if "set" in item:
                    into = oversized if item["set"].get("name") == "oversized" else outsiders
                    for elem in item["set"].get("elem", []):
                        e = elem.get("elem", {}) if isinstance(elem, dict) else {}
                        if "val" in e:
                            into[e["val"]] = into.get(e["val"], 0) + e.get("counter", {}).get("packets", 0)
                elif "rule" in item:
                    rule = item["rule"]
                    packets = sum(x.get("counter", {}).get("packets", 0) for x in rule.get("expr", [])
                                  if isinstance(x, dict))
                    comment = rule.get("comment", "")
                    if comment == "leaked":
                        leaked += packets
                    elif comment == "other":
                        other += packets
                    elif comment in self.hosts and packets:
                        limited[comment] = limited.get(comment, 0) + packets
        role_of = {h.address: role for role, h in self.hosts.items()}
        return {"outsiders": {a: n for a, n in sorted(outsiders.items()) if n}, "rate_limited": limited,
                "oversized": {role_of.get(a, a): n for a, n in sorted(oversized.items()) if n},
                "leaked": leaked, "other": other}

    def remove(self) -> None:
        """The keys and wireguard-go's sockets (after the namespaces are gone)."""
        remove_run(self.run_id)


SOCKET_RE = re.compile(r"^wg(\d+)(a\d+|sim)\.sock$")  # interface_name's sockets: wg<run id><role>


def remove_run(run_id: int) -> None:
    """What an overlay of run `run_id` leaves outside its namespaces: its key folders and control sockets."""
    shutil.rmtree(hostnet.RUN_LOCKS / str(run_id), ignore_errors=True)
    for sock in SOCKETS.glob(f"wg{run_id}*.sock"):
        if (m := SOCKET_RE.match(sock.name)) and int(m.group(1)) == run_id:
            sock.unlink(missing_ok=True)


def remove_stale(report: Callable[[str], None] = lambda _line: None) -> list[str]:
    """`hosts.remove_stale`, then the keys and sockets of every run whose launcher is gone (however it died)."""
    gone = hostnet.remove_stale(report)
    runs = {int(p.name) for p in hostnet.RUN_LOCKS.glob("*") if p.is_dir() and p.name.isdigit()}
    runs |= {int(m.group(1)) for p in SOCKETS.glob("wg*.sock") if (m := SOCKET_RE.match(p.name))}
    for run_id in sorted(r for r in runs if not hostnet.launcher_alive(r)):
        remove_run(run_id)
    return gone
