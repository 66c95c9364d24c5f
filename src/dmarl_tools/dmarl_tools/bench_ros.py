"""`dmarl bench ros`: the grid contract's cost at the message boundary and OccupancyGrid throughput between two
processes over rclpy (Fast DDS, loopback), all in one run.

- to_msg_us / from_msg_us: numpy (H, W) 0/1/2 -> OccupancyGrid and back (our fast path), beside
  `naive_to_msg_us` (assigning the numpy array to `msg.data`, what rclpy does element by element);
- serialize_deserialize_us: rclpy.serialization of one OccupancyGrid, both ways;
- msgs_per_s_50 / msgs_per_s_200: maps received per second by a subscriber process (default QoS).
Run as `python -m dmarl_tools.bench_ros SIZE` it is the subscriber: it counts maps until the publisher's
end marker (frame_id 'end') and prints the count and its receiving rate as JSON.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from typing import Any

import numpy as np

from dmarl_msgs_py import qos, ros
from dmarl_msgs_py.grid import grid_from_msg, grid_to_msg

TOPIC = "/bench/map"


def _time_us(fn, min_seconds: float = 0.3) -> float:
    n, start = 0, time.perf_counter()
    while True:
        fn()
        n += 1
        elapsed = time.perf_counter() - start
        if elapsed >= min_seconds and n >= 5:
            return elapsed / n * 1e6


def conversion_figures(size: int) -> dict[str, float]:
    from nav_msgs.msg import OccupancyGrid
    from rclpy.serialization import deserialize_message, serialize_message

    grid = np.random.default_rng(0).integers(0, 3, (size, size)).astype(np.int8)
    msg = grid_to_msg(grid)
    wire = np.frombuffer(msg.data, np.int8)

    def naive() -> None:
        OccupancyGrid().data = wire  # what assigning a numpy array costs

    return {"to_msg_us": _time_us(lambda: grid_to_msg(grid)), "from_msg_us": _time_us(lambda: grid_from_msg(msg)),
            "naive_to_msg_us": _time_us(naive),
            "serialize_deserialize_us": _time_us(lambda: deserialize_message(serialize_message(msg), OccupancyGrid))}


def throughput(size: int, seconds: float, domain: int) -> dict:
    """Publish as fast as rclpy takes them for `seconds`; the subscriber process reports its rate."""
    import rclpy
    from nav_msgs.msg import OccupancyGrid
    from rclpy.node import Node

    env = ros.loopback_environment(domain=domain)
    sub = subprocess.Popen([sys.executable, "-m", "dmarl_tools.bench_ros", str(size)], stdout=subprocess.PIPE,
                           text=True, env=env)
    context = ros.init(None, domain)
    node = Node("bench_pub", context=context)
    pub = node.create_publisher(OccupancyGrid, TOPIC, qos.DEFAULT)
    end = time.monotonic() + 20
    while pub.get_subscription_count() == 0 and time.monotonic() < end:
        time.sleep(0.01)
    if pub.get_subscription_count() == 0:
        sub.kill()
        raise RuntimeError("bench subscriber never matched")
    assert sub.stdout is not None
    sub.stdout.readline()  # "ready"
    msg = grid_to_msg(np.zeros((size, size), dtype=np.int8))
    sent, start = 0, time.monotonic()
    while time.monotonic() - start < seconds:
        pub.publish(msg)
        sent += 1
    time.sleep(0.3)  # let the subscriber take what is still queued for it before the end marker
    msg.header.frame_id = "end"
    for _ in range(20):  # the end marker may be dropped under keep-last; repeat it
        pub.publish(msg)
        time.sleep(0.01)
    out = sub.communicate(timeout=30)[0]
    node.destroy_node()
    rclpy.shutdown(context=context)
    result = json.loads(out.strip().splitlines()[-1])
    result["sent"] = sent
    result["sent_per_s"] = sent / seconds
    return result


def bench_ros(seconds: float = 2.0) -> dict:
    c50, c200 = conversion_figures(50), conversion_figures(200)
    claim = ros.claim_run_domain()  # a domain no running launch holds, held while the benchmark runs
    try:
        t50 = throughput(50, seconds, claim.domain)
        t200 = throughput(200, seconds, claim.domain)
    finally:
        claim.release()
    return {
        "to_msg_us": {"50x50": round(c50["to_msg_us"], 2), "200x200": round(c200["to_msg_us"], 2)},
        "from_msg_us": {"50x50": round(c50["from_msg_us"], 2), "200x200": round(c200["from_msg_us"], 2)},
        "naive_to_msg_us": {"50x50": round(c50["naive_to_msg_us"], 2), "200x200": round(c200["naive_to_msg_us"], 2)},
        "serialize_deserialize_us": {"50x50": round(c50["serialize_deserialize_us"], 2),
                                     "200x200": round(c200["serialize_deserialize_us"], 2)},
        "msgs_per_s_50": round(t50["received_per_s"]),
        "msgs_per_s_200": round(t200["received_per_s"]),
        "detail": {"50x50": t50, "200x200": t200},
        "middleware": "rmw_fastrtps_cpp",
        "note": "to/from_msg = numpy <-> OccupancyGrid incl. the 0/1/2 <-> 0/100/-1 mapping; msgs/s = received "
        "by a subscriber process, default QoS (reliable, keep-last 10), loopback",
    }


def _subscriber(size: int) -> None:
    import rclpy
    from nav_msgs.msg import OccupancyGrid
    from rclpy.node import Node

    context = ros.init(None)
    node = Node("bench_sub", context=context)
    state: dict[str, Any] = {"n": 0, "first": None, "last": None, "done": False}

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

    node.create_subscription(OccupancyGrid, TOPIC, on_map, qos.DEFAULT)
    print("ready", flush=True)
    ros.spin_until(ros.executor_for(node), lambda: state["done"], 60)
    span = (state["last"] - state["first"]) if state["n"] > 1 else float("nan")
    rate = (state["n"] - 1) / span if state["n"] > 1 and span > 0 else 0.0
    print(json.dumps({"received": state["n"], "received_per_s": rate}), flush=True)
    node.destroy_node()
    rclpy.shutdown(context=context)


if __name__ == "__main__":
    _subscriber(int(sys.argv[1]))
