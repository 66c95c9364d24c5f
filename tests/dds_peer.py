"""A second OS process for the DDS tests: `python dds_peer.py ROLE DOMAIN [ARGS]`."""

import sys
import time

import numpy as np

from dmarl_msgs_py.grid import grid_to_msg, stamp_of
from dmarl_msgs_py.msg import Header, OccupancyGrid, Point, Pose, PoseStamped, Quaternion
from dmarl_msgs_py.node import Node


def wait_matched(pub, timeout=10.0):
    end = time.monotonic() + timeout
    while pub.matched() == 0 and time.monotonic() < end:
        time.sleep(0.01)
    if pub.matched() == 0:
        sys.exit("no subscriber matched")


def main() -> None:
    role, domain = sys.argv[1], int(sys.argv[2])
    node = Node(f"peer_{role.replace('-', '_')}", domain_id=domain)
    if role == "maps":  # publish N maps whose cell (0, 0) carries the index mod 3
        count = int(sys.argv[3])
        pub = node.create_publisher(OccupancyGrid, "/probe/map")
        wait_matched(pub)
        for i in range(count):
            grid = np.full((50, 50), i % 3, dtype=np.int8)
            pub.publish(grid_to_msg(grid, stamp=stamp_of(i)))
            time.sleep(0.002)
        time.sleep(1.0)
    elif role == "latched":  # one transient-local map, then stay alive for late joiners
        pub = node.create_publisher(OccupancyGrid, "/probe/latched", qos="map")
        for i in range(3):
            pub.publish(grid_to_msg(np.full((4, 5), i, dtype=np.int8), stamp=stamp_of(i)))
        print("published", flush=True)
        time.sleep(float(sys.argv[3]))
    elif role == "hostile":
        grids = node.create_publisher(OccupancyGrid, "/probe/map")
        poses = node.create_publisher(PoseStamped, "/probe/pose")
        wait_matched(grids)
        wait_matched(poses)
        good = grid_to_msg(np.zeros((3, 4), dtype=np.int8))
        short = grid_to_msg(np.zeros((3, 4), dtype=np.int8))
        short.data = short.data[:7]  # short data: fewer cells than width x height
        mismatch = grid_to_msg(np.zeros((3, 4), dtype=np.int8))
        mismatch.info.width = 5
        illegal = grid_to_msg(np.zeros((3, 4), dtype=np.int8))
        illegal.data[0] = 120
        for m in (short, mismatch, illegal, short, good):
            grids.publish(m)
        nan_pose = PoseStamped(Header(stamp_of(1), "map"), Pose(Point(float("nan"), 0, 0), Quaternion()))
        poses.publish(nan_pose)
        poses.publish(PoseStamped(Header(stamp_of(2), "map"), Pose(Point(1.0, 2.0, 0.0), Quaternion())))
        time.sleep(1.0)
    else:
        sys.exit(f"unknown role {role}")


if __name__ == "__main__":
    main()
