"""A stand-in robot from outside the project (rclpy, numpy and scipy only; it imports nothing of D-MARL), as a robot
with SLAM and nav2 looks to an explorer: it publishes `map` (nav_msgs/OccupancyGrid at its image's resolution, -1 where
it has not seen, transient local) and `pose` (geometry_msgs/PoseStamped in `map`), and drives to every
`goal_pose` it gets along a shortest path of its true free space, at a speed, seeing a disc around it in which
walls occlude. It writes what it did (each goal with what the two maps it last published say there,
coverage over time) as JSON.

    python standin_robot.py WORLD.pgm RESOLUTION OUT.json [--speed M_PER_S] [--range M] [--seconds S] \
        --ros-args -r __ns:=/robot_0

WORLD.pgm: a binary PGM, 254 free, 0 occupied, 205 unknown (map_server's trinary), top row first.
"""

from __future__ import annotations

import argparse
import array
import json
import math
import signal
import sys
import time
from collections import deque

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order

UNSEEN, FREE, WALL = -1, 0, 100


def read_pgm(path: str) -> np.ndarray:
    """The image as truth: True where free, row 0 at the bottom (the map frame's y up)."""
    data = open(path, "rb").read()
    fields, i = [], 0
    while len(fields) < 4:
        while data[i : i + 1].isspace():
            i += 1
        j = i
        while not data[j : j + 1].isspace():
            j += 1
        fields.append(data[i:j])
        i = j
    w, h = int(fields[1]), int(fields[2])
    pixels = np.frombuffer(data[i + 1 : i + 1 + w * h], dtype=np.uint8).reshape(h, w)
    return np.flipud(pixels > 250).copy()


class StandIn:
    """The robot without DDS: truth, what it has seen, where it is, the path it follows."""

    def __init__(self, free: np.ndarray, resolution: float, sense_range: float, speed: float):
        self.free, self.res, self.speed = free, resolution, speed
        self.seen = np.full(free.shape, UNSEEN, dtype=np.int8)
        self.graph = self._pixel_graph()
        self.reachable = self._reachable_from(self._start())
        self.y, self.x = (float(v) for v in self._start())
        self.path: deque[tuple[int, int]] = deque()
        steps = int(sense_range / resolution)
        angles = np.linspace(0, 2 * np.pi, 8 * steps, endpoint=False)
        radii = np.arange(1, steps + 1)
        self.rays = np.stack([np.rint(np.sin(angles)[:, None] * radii), np.rint(np.cos(angles)[:, None] * radii)],
                             -1).astype(np.int64)  # (rays, steps, 2) [dy, dx]
        self.scan()

    def _start(self) -> tuple[int, int]:
        ys, xs = np.nonzero(self.free)
        centre = np.array(self.free.shape) / 2
        k = int(np.argmin((ys - centre[0]) ** 2 + (xs - centre[1]) ** 2))
        return int(ys[k]), int(xs[k])

    def _pixel_graph(self):
        """The true free pixels as an 8-connected graph (node y * width + x), for shortest paths in C."""
        h, w = self.free.shape
        ys, xs = np.nonzero(self.free)
        rows, cols = [], []
        for dy, dx in ((0, 1), (1, -1), (1, 0), (1, 1)):
            ny, nx = ys + dy, xs + dx
            inside = (ny < h) & (nx >= 0) & (nx < w)
            linked = inside.copy()
            linked[inside] = self.free[ny[inside], nx[inside]]
            rows.append(ys[linked] * w + xs[linked])
            cols.append(ny[linked] * w + nx[linked])
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        return coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(h * w, h * w)).tocsr()

    def _reachable_from(self, start: tuple[int, int]) -> np.ndarray:
        h, w = self.free.shape
        seen = np.zeros(h * w, dtype=bool)
        seen[breadth_first_order(self.graph, start[0] * w + start[1], directed=False, return_predecessors=False)] = True
        return seen.reshape(h, w)

    def scan(self) -> None:
        h, w = self.free.shape
        at = np.array([round(self.y), round(self.x)])
        cells = at + self.rays
        inside = (cells[..., 0] >= 0) & (cells[..., 0] < h) & (cells[..., 1] >= 0) & (cells[..., 1] < w)
        cy, cx = np.clip(cells[..., 0], 0, h - 1), np.clip(cells[..., 1], 0, w - 1)
        blocked = ~self.free[cy, cx] | ~inside
        before = np.cumsum(blocked, axis=1) - blocked  # walls passed before each point of a ray
        visible = inside & (before == 0)
        self.seen[cy[visible], cx[visible]] = np.where(self.free[cy[visible], cx[visible]], FREE, WALL)
        self.seen[at[0], at[1]] = FREE

    def coverage(self) -> float:
        return float(((self.seen == FREE) & self.reachable).sum() / self.reachable.sum())

    def go_to(self, gy: int, gx: int) -> bool:
        """A shortest 8-connected path over true free pixels to the goal; False if it cannot be reached."""
        h, w = self.free.shape
        start = (round(self.y), round(self.x))
        if not (0 <= gy < h and 0 <= gx < w) or not self.reachable[gy, gx]:
            return False
        _, parent = breadth_first_order(self.graph, start[0] * w + start[1], directed=False,
                                        return_predecessors=True)
        path, node = [], gy * w + gx
        while node != start[0] * w + start[1]:
            path.append(divmod(int(node), w))
            node = parent[node]
        self.path = deque(reversed(path))
        return True

    def drive(self, seconds: float) -> None:
        """Move along the path for `seconds` at the speed, scanning every 5 pixels."""
        budget = self.speed * seconds / self.res  # pixels
        moved = 0
        while self.path and budget > 0:
            y, x = self.path.popleft()
            budget -= math.hypot(y - self.y, x - self.x)
            self.y, self.x = float(y), float(x)
            moved += 1
            if moved % 5 == 0:
                self.scan()
        if moved:
            self.scan()


def main() -> int:
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import OccupancyGrid
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.utilities import remove_ros_args

    parser = argparse.ArgumentParser()
    parser.add_argument("world")
    parser.add_argument("resolution", type=float)
    parser.add_argument("out")
    parser.add_argument("--speed", type=float, default=0.5)
    parser.add_argument("--range", type=float, default=3.0)
    parser.add_argument("--seconds", type=float, default=120.0)
    parser.add_argument("--map-period", type=float, default=1.0)
    args = parser.parse_args(remove_ros_args(sys.argv)[1:])
    robot = StandIn(read_pgm(args.world), args.resolution, args.range, args.speed)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=sys.argv, signal_handler_options=SignalHandlerOptions.NO)  # SIGTERM: write the record, leave
    node = rclpy.create_node("standin_robot")
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    map_pub = node.create_publisher(OccupancyGrid, "map", latched)
    pose_pub = node.create_publisher(PoseStamped, "pose", 10)
    started = time.monotonic()
    record: dict = {"goals": [], "coverage": [], "reachable_pixels": int(robot.reachable.sum())}

    def on_goal(msg: PoseStamped) -> None:
        gx = int(math.floor(msg.pose.position.x / args.resolution))
        gy = int(math.floor(msg.pose.position.y / args.resolution))
        h, w = robot.seen.shape
        near = round(1.0 / args.resolution)
        checks = []
        for sent in published:  # what the explorer may have decided on: the last two maps published
            known = int(sent[gy, gx]) if 0 <= gy < h and 0 <= gx < w else None
            window = sent[max(0, gy - near) : gy + near + 1, max(0, gx - near) : gx + near + 1]
            checks.append({"value": known, "unknown_within_one_metre": bool((window == UNSEEN).any())})
        record["goals"].append({"t": time.monotonic() - started, "x": msg.pose.position.x, "y": msg.pose.position.y,
                                "frame": msg.header.frame_id, "in_published_maps": checks,
                                "reached": robot.go_to(gy, gx)})

    node.create_subscription(PoseStamped, "goal_pose", on_goal, 10)

    published = [robot.seen.copy()]

    def publish() -> None:
        published.append(robot.seen.copy())
        del published[:-2]
        stamp = node.get_clock().now().to_msg()
        grid = OccupancyGrid()
        grid.header.stamp, grid.header.frame_id = stamp, "map"
        grid.info.resolution = args.resolution
        grid.info.height, grid.info.width = robot.seen.shape
        grid.data = array.array("b", robot.seen.ravel().tobytes())
        map_pub.publish(grid)

    last_map = -math.inf
    tick = 0.05
    while rclpy.ok() and not stop and time.monotonic() - started < args.seconds:
        rclpy.spin_once(node, timeout_sec=tick)
        robot.drive(tick)
        now = time.monotonic() - started
        pose = PoseStamped()
        pose.header.stamp, pose.header.frame_id = node.get_clock().now().to_msg(), "map"
        pose.pose.position.x = (robot.x + 0.5) * args.resolution
        pose.pose.position.y = (robot.y + 0.5) * args.resolution
        pose.pose.orientation.w = 1.0
        pose_pub.publish(pose)
        if now - last_map >= args.map_period:
            publish()
            last_map = now
            record["coverage"].append([now, robot.coverage()])
    record["final_coverage"] = robot.coverage()
    with open(args.out, "w") as f:
        json.dump(record, f)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
