"""An outsider host on a `dmarl launch --hosts` run's bridge, for the tests and `dmarl bench launch --hosts`: a
network namespace of its own with a veth port on the run's bridge, bridge address `OUTSIDER_ADDRESS`, the run's
domain id and SUBNET discovery, as someone who plugged a computer into the robots' network would have. It runs
`dmarl_tools.flood` (malformed messages on every topic an agent reads, a forged end of run among them, as fast as
rclpy publishes) and a UDP blast (`python -m dmarl_tools.outsider blast SECONDS ADDRESSES`) at every host's DDS
and WireGuard ports, from its own address and from forged ones (a robot's bridge address: only its key would make
WireGuard take the packet).
"""

from __future__ import annotations

import os
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager

from dmarl_bringup.hosts import remove_namespaces
from dmarl_bringup.overlay import WIREGUARD_PORT
from dmarl_msgs_py import ros

OUTSIDER_ADDRESS = "198.18.0.250"
PORT = "outsider"  # its port on the run's bridge
DDS_PORTS = (7400, 7401, 7410, 7411, 7412, 7413, 7414, 7415)  # domain 0's discovery and user-data ports
_RTPS = b"RTPS\x02\x03\x01\x0f" + bytes(12) + b"\x15\x05\x00\x20" + bytes(32)  # an RTPS header and a DATA stub


def _udp_datagram(src: str, dst: str, sport: int, dport: int, payload: bytes) -> bytes:
    """An IPv4 + UDP datagram with any source address (checksums: IPv4's filled by the kernel, UDP's left 0)."""
    udp = struct.pack("!HHHH", sport, dport, 8 + len(payload), 0) + payload
    ip = struct.pack("!BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, 0, 64, socket.IPPROTO_UDP, 0,
                     socket.inet_aton(src), socket.inet_aton(dst))
    return ip + udp


def blast(seconds: float, addresses: list[str], forged_sources: list[str]) -> int:
    """Datagrams at every address's DDS and WireGuard ports for `seconds`, as fast as one process sends: from
    this host, and with each of `forged_sources` as the source (raw socket); the number sent."""
    plain = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    raw = socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW) if forged_sources else None
    junk = os.urandom(148)  # a WireGuard message type byte and noise
    forged = [(_udp_datagram(src, dst, WIREGUARD_PORT, WIREGUARD_PORT, b"\x01\x00\x00\x00" + junk), dst)
              for src in forged_sources for dst in addresses if src != dst]
    targets = [(a, p) for a in addresses for p in (*DDS_PORTS, WIREGUARD_PORT)]
    sent, end = 0, time.monotonic() + seconds
    while time.monotonic() < end:
        for target in targets:
            try:
                plain.sendto(_RTPS, target)
                sent += 1
            except OSError:  # a full queue or a host gone: go on
                pass
        if raw is not None:
            for datagram, dst in forged:
                try:
                    raw.sendto(datagram, (dst, 0))
                    sent += 1
                except OSError:
                    pass
    return sent


@contextmanager
def plugged_in(switch: str, bridge: str, domain: int, addresses: list[str], forged_sources: list[str],
               seconds: float = 600.0, num_agents: int = 4) -> Iterator[dict]:
    """The outsider on the bridge `bridge` of namespace `switch`, flooding and blasting for up to `seconds` (both
    at the lowest CPU priority: a real outsider brings its own computer, here it shares the run's cores); yields
    a dict that gets the messages and datagrams sent once they stop. Everything it made goes at the end."""
    netns = f"outsider-{os.getpid()}"  # not a run's name (hosts.NAMESPACE_RE): no launcher removes it
    env = ros.loopback_environment()

    def ip(*args: str) -> None:
        subprocess.run(["ip", *args], check=True, capture_output=True, env=env)

    sent: dict = {}
    procs: list[subprocess.Popen] = []
    subprocess.run(["ip", "netns", "delete", netns], capture_output=True, env=env)
    ip("netns", "add", netns)
    try:
        ip("link", "add", "eth0", "netns", netns, "type", "veth", "peer", "name", PORT, "netns", switch)
        ip("-n", switch, "link", "set", PORT, "master", bridge, "up")
        ip("-n", netns, "link", "set", "lo", "up")
        ip("-n", netns, "addr", "add", f"{OUTSIDER_ADDRESS}/24", "dev", "eth0")
        ip("-n", netns, "link", "set", "eth0", "up")
        ip("-n", netns, "route", "add", "224.0.0.0/4", "dev", "eth0")
        inside = ["ip", "netns", "exec", netns, "nice", "-n", "19", sys.executable, "-m"]
        flood = subprocess.Popen([*inside, "dmarl_tools.flood", "malformed", str(seconds), str(num_agents), "0"],
                                 stdout=subprocess.PIPE, text=True, env=ros.hosts_environment(domain))
        procs.append(flood)
        assert flood.stdout is not None
        if flood.stdout.readline().strip() != "attacking":
            raise RuntimeError("the outsider's flood did not start")
        procs.append(subprocess.Popen([*inside, "dmarl_tools.outsider", "blast", str(seconds), ",".join(addresses),
                                       ",".join(forged_sources)], stdout=subprocess.PIPE, text=True, env=env))
        yield sent
    finally:
        for p in procs:
            p.terminate()
        for name, p in zip(("flood_messages", "blast_datagrams"), procs, strict=False):
            try:
                out = p.communicate(timeout=30)[0].split()
                sent[name] = int(out[-1]) if out and out[-1].isdigit() else None
            except subprocess.TimeoutExpired:
                p.kill()
        remove_namespaces([netns])  # with whatever still runs inside


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) not in (3, 4) or argv[0] != "blast":
        print("usage: python -m dmarl_tools.outsider blast SECONDS ADDR[,ADDR...] [FORGED_SOURCE[,...]]",
              file=sys.stderr)
        return 2
    import signal

    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    seconds = float(argv[1])
    addresses = argv[2].split(",")
    forged = argv[3].split(",") if len(argv) == 4 and argv[3] else []
    total, end = 0, time.monotonic() + seconds
    while not stop["now"] and time.monotonic() < end:
        total += blast(min(0.5, end - time.monotonic()), addresses, forged)
    print(total, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
