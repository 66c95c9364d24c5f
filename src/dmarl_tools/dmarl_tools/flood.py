"""An outsider that floods a run's topics, for the reliability tests and `dmarl bench flood`:
`python -m dmarl_tools.flood KIND SECONDS [AGENTS [ROUNDS_PER_S]]` on the run's domain (ROS_DOMAIN_ID). It prints
"attacking" once its publishers exist, then publishes one round of messages after another for SECONDS: as fast
as rclpy lets it, or ROUNDS_PER_S rounds a second (0: full rate).

- malformed: well-typed but malformed messages on every topic an agent reads: 0 x 0, 10 x 10 and 1 x 1 maps,
  maps stamped step 10^6, poses at cell 10^9, a status {"step": 50.0, "done": true};
- huge: a 3163 x 3163 grid (10^7 cells, 10 MB on the wire) on every /agent_k/global_map.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from dmarl_msgs_py import ros, topics
from dmarl_msgs_py.grid import cell_to_pose, grid_to_msg, stamp_of

KINDS = ("malformed", "huge")
HUGE_SIDE = 3163  # 3163^2 ~ 10^7 cells


def _messages(kind: str, num_agents: int) -> list[tuple[str, type, object]]:
    """(topic, type, message) of one round of the flood, on the run's own topics (an informed outsider: it reads
    names, types and QoS from the graph, as `ros2 topic info -v` shows them)."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import OccupancyGrid
    from std_msgs.msg import String

    if kind == "huge":
        huge = grid_to_msg(np.zeros((HUGE_SIDE, HUGE_SIDE), np.int8), stamp=stamp_of(1))
        return [(topics.global_map(k), OccupancyGrid, huge) for k in range(num_agents)]
    empty = grid_to_msg(np.zeros((1, 1), np.int8))
    empty.info.width = empty.info.height = 0
    empty.data = []
    maps = [empty, grid_to_msg(np.zeros((10, 10), np.int8)), grid_to_msg(np.zeros((1, 1), np.int8)),
            grid_to_msg(np.zeros((50, 50), np.int8), stamp=stamp_of(10**6))]
    out: list[tuple[str, type, object]] = []
    for k in range(num_agents):
        for name in ("local_map", "transmission_map", "global_map"):
            out += [(topics.AGENT_TOPICS[name].full_name(k), OccupancyGrid, m) for m in maps]
        out.append((topics.pose(k), PoseStamped, cell_to_pose(10**9, 10**9, 0.5)))
    out.append((topics.STATUS, String, String(data='{"step": 50.0, "done": true}')))
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not 2 <= len(argv) <= 4 or argv[0] not in KINDS:
        print(f"usage: python -m dmarl_tools.flood {{{','.join(KINDS)}}} SECONDS [AGENTS [ROUNDS_PER_S]]",
              file=sys.stderr)
        return 2
    kind, seconds = argv[0], float(argv[1])
    num_agents = int(argv[2]) if len(argv) > 2 else 4
    rate = float(argv[3]) if len(argv) > 3 else 0.0
    from rclpy.node import Node

    context = ros.init(None)
    node = Node(f"flood_{kind}", context=context)
    stopper = ros.Stopper().install()
    messages = _messages(kind, num_agents)
    profiles = {name: topic.qos for name, topic in topics.run_topics(num_agents)}
    pubs = {name: node.create_publisher(msg_type, name, profiles[name]) for name, msg_type, _ in messages}
    print("attacking", flush=True)
    end = time.monotonic() + seconds
    sent = 0
    while time.monotonic() < end and not stopper.stopping:
        for name, _, msg in messages:
            pubs[name].publish(msg)
            sent += 1
        if rate > 0:
            time.sleep(1.0 / rate)
    print(f"sent {sent}", flush=True)
    node.destroy_node()
    import rclpy

    rclpy.shutdown(context=context)
    return 0


if __name__ == "__main__":
    sys.exit(main())
