"""QoS profiles of the deployment as rclpy `QoSProfile`s (ROS 2 Jazzy defaults), and their rosbag2 YAML form
for recordings (`offered_qos_profiles` in an MCAP channel's metadata)."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

DEFAULT = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                     history=HistoryPolicy.KEEP_LAST)
"""actions and partner lists: reliable, volatile, keep-last 10"""
STEP_DATA = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                       history=HistoryPolicy.KEEP_LAST)
"""what a step carries: local maps, transmission maps, poses, exchanged global maps; keep-last 10. The depth is
a trade-off that only authentication would remove (docs/reliability.md, "Floods"). DDS keeps the last samples
of a topic from all its writers together, so an outsider flooding a topic faster than the agent takes pushes
the rightful sample out: a deeper queue survives a faster flood (at depth 3 a flood of 50 rounds a second
already broke the run, at 10 it does not). And a reader's history holds each sample whole, with no size bound in
these wheels, so the depth also bounds an agent's memory under a flood of oversized maps (depth x size per
topic: at depth 100 an agent grew to 3.2 GiB under 10 MB maps, at 10 to 2.3 x, at 3 to 1.5 x)."""
MAP = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                 history=HistoryPolicy.KEEP_LAST)
"""/map and /exploration_status: latched like nav2's /map (reliable, transient-local, keep-last 1)"""
RECORD = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                    history=HistoryPolicy.KEEP_LAST)
"""a recorder: reliable with a deep queue, so a busy recorder loses nothing"""
CLOCK = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                   history=HistoryPolicy.KEEP_LAST)
"""/clock: keep-last 1 (rclpy's time source subscribes best-effort, which a reliable writer serves)"""

ROSOUT = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                    history=HistoryPolicy.KEEP_LAST)
"""/rosout as rclpy's loggers publish it (reliable, transient-local, keep-last 1000): a recorder hears the log lines
written before it joined"""

_INFINITE = {"sec": 2147483647, "nsec": 4294967295}


def rosbag2_dict(profile: QoSProfile) -> dict:
    """One offered QoS profile as a version-9 rosbag2 metadata.yaml lists it (names, not numbers)."""
    return {"history": profile.history.name.lower(), "depth": profile.depth,
            "reliability": profile.reliability.name.lower(), "durability": profile.durability.name.lower(),
            "deadline": dict(_INFINITE), "lifespan": dict(_INFINITE), "liveliness": "automatic",
            "liveliness_lease_duration": dict(_INFINITE), "avoid_ros_namespace_conventions": False}


def rosbag2_yaml(profile: QoSProfile) -> str:
    """The `offered_qos_profiles` text rosbag2 writes for one publisher with this profile."""
    return (f"- history: {int(profile.history)}\n  depth: {profile.depth}\n"
            f"  reliability: {int(profile.reliability)}\n  durability: {int(profile.durability)}\n"
            f"  deadline:\n    sec: {_INFINITE['sec']}\n    nsec: {_INFINITE['nsec']}\n"
            f"  lifespan:\n    sec: {_INFINITE['sec']}\n    nsec: {_INFINITE['nsec']}\n"
            f"  liveliness: 1\n  liveliness_lease_duration:\n    sec: {_INFINITE['sec']}\n"
            f"    nsec: {_INFINITE['nsec']}\n  avoid_ros_namespace_conventions: false\n")
