"""QoS profiles of the deployment as rclpy `QoSProfile`s (ROS 2 Jazzy defaults), and their rosbag2 YAML form
for recordings (`offered_qos_profiles` in an MCAP channel's metadata)."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

DEFAULT = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                     history=HistoryPolicy.KEEP_LAST)
"""observations, poses, actions, exchanged maps: reliable, volatile, keep-last 10"""
MAP = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                 history=HistoryPolicy.KEEP_LAST)
"""/map and /exploration_status: latched like nav2's /map (reliable, transient-local, keep-last 1)"""
RECORD = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                    history=HistoryPolicy.KEEP_LAST)
"""a recorder: reliable with a deep queue, so a busy recorder loses nothing"""
CLOCK = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                   history=HistoryPolicy.KEEP_LAST)
"""/clock: keep-last 1 (rclpy's time source subscribes best-effort, which a reliable writer serves)"""

_INFINITE = {"sec": 2147483647, "nsec": 4294967295}


def rosbag2_yaml(profile: QoSProfile) -> str:
    """The `offered_qos_profiles` text rosbag2 writes for one publisher with this profile."""
    return (f"- history: {int(profile.history)}\n  depth: {profile.depth}\n"
            f"  reliability: {int(profile.reliability)}\n  durability: {int(profile.durability)}\n"
            f"  deadline:\n    sec: {_INFINITE['sec']}\n    nsec: {_INFINITE['nsec']}\n"
            f"  lifespan:\n    sec: {_INFINITE['sec']}\n    nsec: {_INFINITE['nsec']}\n"
            f"  liveliness: 1\n  liveliness_lease_duration:\n    sec: {_INFINITE['sec']}\n"
            f"    nsec: {_INFINITE['nsec']}\n  avoid_ros_namespace_conventions: false\n")
