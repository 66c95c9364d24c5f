"""`dmarl bench dds`: codec speed (ours vs cyclonedds-python's element-wise codec, same run) and
OccupancyGrid messages/s from a publisher process to a subscriber process on loopback.

Run as `python -m dmarl_tools.bench_dds DOMAIN SIZE` it is the subscriber: it counts samples until the
publisher's last one (header frame_id 'end') and prints the count and the receiving rate.
"""

import json
import os
import subprocess
import sys
import time

import numpy as np

from dmarl_msgs_py.grid import grid_to_msg
from dmarl_msgs_py.msg import OccupancyGrid, standard_deserialize, standard_serialize
from dmarl_msgs_py.node import Node


def _time_us(fn, min_seconds: float = 0.5) -> float:
    n, start = 0, time.perf_counter()
    while True:
        fn()
        n += 1
        elapsed = time.perf_counter() - start
        if elapsed >= min_seconds and n >= 5:
            return elapsed / n * 1e6


def codec_figures(size: int) -> tuple[float, float]:
    rng = np.random.default_rng(size)
    msg = grid_to_msg(rng.integers(0, 3, size=(size, size)).astype(np.int8))
    raw = msg.serialize()
    assert raw == standard_serialize(msg)
    ours = _time_us(lambda: OccupancyGrid.deserialize(msg.serialize()))
    theirs = _time_us(lambda: standard_deserialize(OccupancyGrid, standard_serialize(msg)))
    return ours, theirs


def throughput(size: int, seconds: float, domain: int) -> dict:
    """Publish as fast as the writer takes them for `seconds`; the subscriber process reports its rate."""
    sub = subprocess.Popen([sys.executable, "-m", "dmarl_tools.bench_dds", str(domain), str(size)],
                           stdout=subprocess.PIPE, text=True)
    node = Node("bench_pub", domain_id=domain)
    pub = node.create_publisher(OccupancyGrid, "/bench/map")
    end = time.monotonic() + 15
    while pub.matched() == 0 and time.monotonic() < end:
        time.sleep(0.01)
    if pub.matched() == 0:
        sub.kill()
        raise RuntimeError("bench subscriber never matched")
    assert sub.stdout is not None
    sub.stdout.readline()  # "ready"
    msg = grid_to_msg(np.zeros((size, size), dtype=np.int8))
    sent, start = 0, time.monotonic()
    while time.monotonic() - start < seconds:
        pub.publish(msg)
        sent += 1
    msg.header.frame_id = "end"
    for _ in range(20):  # the end marker may be dropped under keep-last; repeat it
        pub.publish(msg)
        time.sleep(0.01)
    out = sub.communicate(timeout=30)[0]
    node.close()
    result = json.loads(out.strip().splitlines()[-1])
    result["sent"] = sent
    result["sent_per_s"] = sent / seconds
    return result


def bench_dds(seconds: float = 2.0, domain: int | None = None) -> dict:
    domain = 200 + os.getpid() % 30 if domain is None else domain
    ours50, std50 = codec_figures(50)
    ours200, std200 = codec_figures(200)
    t50 = throughput(50, seconds, domain)
    t200 = throughput(200, seconds, domain + 1)
    return {
        "codec_us": {"50x50": round(ours50, 2), "200x200": round(ours200, 2)},
        "standard_codec_us": {"50x50": round(std50, 2), "200x200": round(std200, 2)},
        "codec_speedup": {"50x50": round(std50 / ours50, 1), "200x200": round(std200 / ours200, 1)},
        "msgs_per_s_50": round(t50["received_per_s"]),
        "msgs_per_s_200": round(t200["received_per_s"]),
        "detail": {"50x50": t50, "200x200": t200},
        "note": "codec = encode + decode of one OccupancyGrid; msgs/s = received by a subscriber process, "
        "default QoS (reliable, keep-last 10), loopback",
    }


def _subscriber(domain: int, size: int) -> None:
    node = Node("bench_sub", domain_id=domain)
    state = {"n": 0, "first": None, "last": None, "done": False}

    def on_map(msg: OccupancyGrid) -> None:
        now = time.monotonic()
        if msg.header.frame_id == "end":
            state["done"] = True
            return
        if msg.info.width != size:
            return
        state["n"] += 1
        state["first"] = state["first"] or now
        state["last"] = now

    node.create_subscription(OccupancyGrid, "/bench/map", on_map)
    print("ready", flush=True)
    node.spin(until=lambda: state["done"], timeout_s=60)
    span = (state["last"] or 0) - (state["first"] or 0)
    rate = state["n"] / span if span > 0 else 0.0
    print(json.dumps({"received": state["n"], "received_per_s": rate}), flush=True)
    node.close()


if __name__ == "__main__":
    _subscriber(int(sys.argv[1]), int(sys.argv[2]))
