"""The real-time world as a node (`dmarl_realtime`, started by `dmarl launch --realtime`): robots with continuous
positions, a lidar, SLAM and nav2 stand-ins (`dmarl_sim.realtime`), for agent nodes on the goal interface, unchanged.

Every `dt` of simulated time it publishes /clock, and each robot's pose on /robot_k/pose; every `map_period` each
robot's own map on /robot_k/map (latched, at the map's resolution; `map_latency` seconds late where maps come
late). A goal on /robot_k/goal_pose is driven to along a path planned on the robot's own map, planned again once a
second while a wall it did not know blocks the way (as nav2 does). It is the radio too: robot j hears robot k's pose
and shared_map on `topics.radio_ns(j, k)` only while the two are within `comm_range`, and loses each relayed map
at `drop_rate`. Simulated time runs `speed_up` times faster than the wall clock (the agents run on /clock).

The run ends when the team knows `target` of the reachable free space, when every robot still running says nothing
is left to explore, or at `horizon` simulated seconds. /exploration_status carries {step, t, coverage, done, ...};
`out` gets the metrics (seconds_to_target, distance, goals, exchanges, the real-time factor) and final.png beside.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections import deque
from functools import partial
from pathlib import Path

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from dmarl_core.cells import FREE
from dmarl_core.fileio import check_writable
from dmarl_core.maps import read_map_file
from dmarl_msgs_py import qos, ros, topics
from dmarl_msgs_py.exit_codes import ExitCode
from dmarl_msgs_py.params import declare
from dmarl_msgs_py.validate import Rejections

from .realtime import RealtimeSettings, RealtimeWorld, starts_for
from .render import write_run_results

REPLAN_PERIOD_S = 1.0  # nav2's default: the path is planned again once a second while the goal stands
RELAY_PERIOD_S = 0.5  # the radio relays teammates' poses this often (the agents' decisions are 2 Hz)
STATUS_PERIOD_S = 1.0
MAX_STATUS_CHARS = 1 << 16  # an agent's explore_status is a few hundred characters


def stamp(t: float) -> Time:
    ns = int(round(t * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class RealtimeWorldNode(Node):
    def __init__(self, context, stopper: ros.Stopper | None = None, parameter_overrides=None):
        super().__init__("dmarl_realtime", context=context, parameter_overrides=parameter_overrides or [])
        self.stopper = stopper or ros.Stopper()
        map_file = declare(self, "map", "", "the world: a map_server YAML (its pixels are the truth)")
        self.N = declare(self, "num_agents", 3, "robots", positive=True)
        cell = declare(self, "cell_size", 0.5, "the policy's cell (m): the lattice the start cells are drawn on",
                       positive=True)
        self.seed = declare(self, "seed", 0, "the start cells and the radio's losses")
        settings = RealtimeSettings(
            speed=declare(self, "speed", 0.5, "m/s a robot drives", positive=True),
            sense_range=declare(self, "sense_range", 3.0, "m a robot's lidar sees (walls occlude)", positive=True),
            comm_range=declare(self, "comm_range", 5.0, "m within which robots hear each other (r_c)", positive=True),
            dt=declare(self, "dt", 0.1, "simulated seconds per tick", positive=True),
            target=declare(self, "target", 0.9, "share of the reachable free space known to the team that ends a run",
                           positive=True),
            horizon=declare(self, "horizon", 1800.0, "simulated seconds before the run counts as failed",
                            positive=True))
        self.speed_up = declare(self, "speed_up", 1.0, "simulated seconds per wall-clock second", positive=True)
        self.map_period = declare(self, "map_period", 1.0, "simulated seconds between two maps of a robot (SLAM)",
                                  positive=True)
        self.map_latency = declare(self, "map_latency", 0.0, "simulated seconds a map comes late")
        self.drop_rate = declare(self, "drop_rate", 0.0, "share of the relayed shared maps the radio loses")
        self.startup_timeout = declare(self, "startup_timeout", 90.0, "wall seconds to wait for every agent",
                                       positive=True)
        self.policy_name = declare(self, "policy_name", "", "the agents' policy, for the record")
        self.out = declare(self, "out", "", "write the run's metrics (JSON) here, final.png beside")
        if not map_file:
            raise ValueError("parameter map is required (a map_server YAML)")
        if self.map_latency < 0:
            raise ValueError(f"parameter map_latency must be >= 0, got {self.map_latency}")
        if not 0 <= self.drop_rate < 1:
            raise ValueError(f"parameter drop_rate must be in [0, 1), got {self.drop_rate}")
        if self.out:
            check_writable(self.out, "parameter out")
        self.map_file = Path(map_file)
        pixels, res, (ox, oy, _yaw) = read_map_file(self.map_file)
        self.truth = np.asarray(pixels).copy()
        starts = starts_for(self.map_file, self.N, cell, settings.comm_range, self.seed)
        self.world = RealtimeWorld(self.truth == FREE, res, (ox, oy), cell, starts, settings)
        self.starts = [[round(x, 3), round(y, 3)] for x, y in starts]
        self.settings = settings
        self.rng = np.random.default_rng([self.seed, 7])  # the radio's losses
        self.rejections = Rejections(self.get_logger())
        goal = topics.GOAL_TOPICS
        self.clock_pub = self.create_publisher(Clock, topics.CLOCK, qos.CLOCK)
        self.status_pub = self.create_publisher(String, topics.STATUS, qos.MAP)
        self.map_pubs = [self.create_publisher(OccupancyGrid, self._robot(k, "map"), goal["map"].qos)
                         for k in range(self.N)]
        self.pose_pubs = [self.create_publisher(PoseStamped, self._robot(k, "pose"), goal["pose"].qos)
                          for k in range(self.N)]
        self.relay_pose = {(j, k): self.create_publisher(PoseStamped, f"{topics.radio_ns(j, k)}/pose",
                                                         goal["pose"].qos)
                           for j in range(self.N) for k in range(self.N) if j != k}
        self.relay_map = {(j, k): self.create_publisher(OccupancyGrid, f"{topics.radio_ns(j, k)}/shared_map",
                                                        goal["shared_map"].qos)
                          for j in range(self.N) for k in range(self.N) if j != k}
        for k in range(self.N):
            self._subscribe(PoseStamped, self._robot(k, "goal_pose"), partial(self._on_goal, k), goal["goal_pose"].qos)
            self._subscribe(OccupancyGrid, self._robot(k, "shared_map"), partial(self._on_shared, k),
                            goal["shared_map"].qos)
            self._subscribe(String, self._robot(k, "explore_status"), partial(self._on_explore_status, k),
                            goal["explore_status"].qos)
        self.goal: list[tuple[float, float] | None] = [None] * self.N
        self.planned_at = [0.0] * self.N
        self.goal_log: list[list[dict]] = [[] for _ in range(self.N)]
        self.robot_state = [""] * self.N
        self.pending_maps: list[deque] = [deque() for _ in range(self.N)]
        self.exchanges = {"sent": 0, "delivered": 0, "lost": 0, "out_of_range": 0}
        self.shares = [0] * self.N
        self.curve: list[tuple[float, float]] = []
        self.reached_at: float | None = None
        self.end_reason = ""
        self.ticks = 0
        self.wall_start = self.wall_seconds = 0.0
        self.executor_ = ros.executor_for(self)
        self.get_logger().info(f"{self.N} robots on {self.map_file.name} ({self.truth.shape[1]} x "
                               f"{self.truth.shape[0]} pixels of {res:g} m), {self.speed_up:g} x real time")

    @staticmethod
    def _robot(k: int, name: str) -> str:
        return f"{topics.robot_ns(k)}/{topics.GOAL_TOPICS[name].name}"

    def _subscribe(self, msg_type, name: str, handler, profile) -> None:
        self.create_subscription(msg_type, name, self.rejections.guard(name, handler), profile)

    # ------------------------------------------------------------------ what the robots' agents send

    def _on_goal(self, k: int, msg: PoseStamped) -> None:
        if msg.header.frame_id not in ("", "map"):
            raise ValueError(f"a goal in frame {msg.header.frame_id!r}; the world's frame is 'map'")
        x, y = float(msg.pose.position.x), float(msg.pose.position.y)
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError("a goal that is not finite")
        self.goal[k] = (x, y)
        self.planned_at[k] = self.world.t
        planned = self.world.set_goal(k, x, y)
        self.goal_log[k].append({"t": round(self.world.t, 2), "x": round(x, 3), "y": round(y, 3),
                                 "planned": planned})

    def _on_shared(self, k: int, msg: OccupancyGrid) -> None:
        if len(msg.data) > self.truth.size:  # a shared map is at the policy's cells, coarser than the map's pixels
            raise ValueError(f"a shared map of {len(msg.data)} cells, more than the map's {self.truth.size} pixels")
        self.shares[k] += 1
        near = self.world.in_range()
        for j in range(self.N):
            if j == k:
                continue
            self.exchanges["sent"] += 1
            if not near[j, k]:
                self.exchanges["out_of_range"] += 1
            elif self.rng.random() < self.drop_rate:
                self.exchanges["lost"] += 1
            else:
                self.relay_map[(j, k)].publish(msg)
                self.exchanges["delivered"] += 1

    def _on_explore_status(self, k: int, msg: String) -> None:
        if len(msg.data) > MAX_STATUS_CHARS:
            raise ValueError(f"an explore_status of {len(msg.data)} characters")
        status = json.loads(msg.data)  # a bad one raises ValueError: rejected and counted
        state = status.get("state", "") if isinstance(status, dict) else ""
        self.robot_state[k] = state if isinstance(state, str) else ""

    # ------------------------------------------------------------------ what the world publishes

    def _pose_msg(self, k: int) -> PoseStamped:
        r = self.world.robots[k]
        msg = PoseStamped()
        msg.header.stamp, msg.header.frame_id = stamp(self.world.t), "map"
        msg.pose.position.x, msg.pose.position.y = r.x, r.y
        msg.pose.orientation.w = 1.0
        return msg

    def _map_msg(self, k: int, seen: np.ndarray, t: float) -> OccupancyGrid:
        import array

        msg = OccupancyGrid()
        msg.header.stamp, msg.header.frame_id = stamp(t), "map"
        h, w = seen.shape
        msg.info.resolution, msg.info.height, msg.info.width = float(self.world.res), h, w
        msg.info.origin.position.x, msg.info.origin.position.y = self.world.origin
        msg.info.origin.orientation.w = 1.0
        msg.data = array.array("b", seen.tobytes())
        return msg

    def _publish_maps(self) -> None:
        t = self.world.t
        if self.ticks % max(1, round(self.map_period / self.settings.dt)) == 0:
            for k in range(self.N):
                self.pending_maps[k].append((t + self.map_latency, t, self.world.seen[k].copy()))
        for k in range(self.N):
            while self.pending_maps[k] and self.pending_maps[k][0][0] <= t + 1e-9:
                _due, taken, seen = self.pending_maps[k].popleft()
                self.map_pubs[k].publish(self._map_msg(k, seen, taken))

    def _publish_tick(self) -> None:
        self.clock_pub.publish(Clock(clock=stamp(self.world.t)))
        poses = [self._pose_msg(k) for k in range(self.N)]
        for k in range(self.N):
            self.pose_pubs[k].publish(poses[k])
        if self.ticks % max(1, round(RELAY_PERIOD_S / self.settings.dt)) == 0:
            near = self.world.in_range()
            for (j, k), pub in self.relay_pose.items():
                if near[j, k]:
                    pub.publish(poses[k])
        self._publish_maps()

    def publish_status(self, done: bool = False, **extra) -> None:
        status = {"step": self.ticks, "t": round(self.world.t, 2), "coverage": round(self.world.coverage(), 4),
                  "done": done, "success": self.reached_at is not None, "robots": self.robot_state, **extra}
        self.status_pub.publish(String(data=json.dumps(status)))

    # ------------------------------------------------------------------ the run

    def wait_for_agents(self) -> None:
        """Until every robot's agent reads its map and sends goals (the clock stands at 0 meanwhile)."""
        def ready() -> bool:
            return all(self.count_subscribers(self._robot(k, "map")) > 0
                       and self.count_publishers(self._robot(k, "goal_pose")) > 0 for k in range(self.N))

        self._publish_tick()
        if not ros.spin_until(self.executor_, ready, self.startup_timeout, lambda: self.stopper.stopping):
            if self.stopper.stopping:
                raise KeyboardInterrupt
            missing = [k for k in range(self.N) if self.count_publishers(self._robot(k, "goal_pose")) == 0]
            raise TimeoutError(f"no agent publishes goal_pose for robots {missing} after {self.startup_timeout:g} s")
        self._publish_tick()  # the maps again, now that every agent reads them

    def _replan_blocked(self) -> None:
        for k, goal in enumerate(self.goal):
            if goal is None or not self.world.idle(k):
                continue
            r = self.world.robots[k]
            if math.hypot(r.x - goal[0], r.y - goal[1]) <= self.world.res:
                self.goal[k] = None  # reached
            elif self.world.t - self.planned_at[k] >= REPLAN_PERIOD_S - 1e-9:
                self.planned_at[k] = self.world.t
                self.world.plan(k, *goal)

    def _ended(self) -> bool:
        s = self.settings
        coverage = self.world.coverage()
        if self.ticks % max(1, round(STATUS_PERIOD_S / s.dt)) == 0:
            self.curve.append((round(self.world.t, 1), round(coverage, 4)))
            running = [k for k in range(self.N) if self.count_publishers(self._robot(k, "goal_pose")) > 0]
            if running and all(self.robot_state[k] == "done" for k in running):
                self.end_reason = "every robot still running found nothing left to explore"
                return True
            self.publish_status()
        if coverage >= s.target:
            self.reached_at = self.world.t
            self.end_reason = f"the team knows {s.target:.0%} of the reachable free space"
            return True
        if self.world.t >= s.horizon - 1e-9:
            self.end_reason = f"the horizon of {s.horizon:g} simulated s"
            return True
        return False

    def run(self) -> None:
        """Tick the world at `speed_up` x real time until it ends or a signal comes."""
        period = self.settings.dt / self.speed_up
        self.wall_start = time.monotonic()
        while not self.stopper.stopping:
            due = self.wall_start + (self.ticks + 1) * period
            ros.spin_until(self.executor_, None, max(0.0, due - time.monotonic()), lambda: self.stopper.stopping)
            self.world.tick()
            self.ticks += 1
            self._replan_blocked()
            self._publish_tick()
            if self._ended():
                break
        self.wall_seconds = time.monotonic() - self.wall_start

    def metrics(self) -> dict:
        w, s = self.world, self.settings
        return {
            "world": "realtime", "map": str(self.map_file), "policy": self.policy_name, "agents": self.N,
            "success": self.reached_at is not None,
            "seconds_to_target": round(self.reached_at if self.reached_at is not None else w.t, 2),
            "simulated_seconds": round(w.t, 2), "end": self.end_reason, "coverage": round(w.coverage(), 4),
            "distance_m": [round(r.distance, 2) for r in w.robots], "goals": [len(g) for g in self.goal_log],
            "stops_before_unknown_walls": [r.stops for r in w.robots], "shares": self.shares,
            "exchanges": self.exchanges,
            "speed_up": self.speed_up, "wall_seconds": round(self.wall_seconds, 2),
            "real_time_factor": round(w.t / self.wall_seconds, 2) if self.wall_seconds > 0 else None,
            "settings": {**{k: getattr(s, k) for k in ("speed", "sense_range", "comm_range", "dt", "target",
                                                       "horizon")},
                         "map_period": self.map_period, "map_latency": self.map_latency, "drop_rate": self.drop_rate,
                         "seed": self.seed},
            "starts": self.starts,
            "goal_log": self.goal_log, "coverage_curve": self.curve, "rejected": self.rejections.as_dict(),
            "trajectories": [r.trajectory[::10] for r in w.robots],
        }

    def write_picture(self, path: Path) -> None:
        """final.png: the team's map with every trajectory, then each robot's own map (pixels as cells)."""
        from .render import run_figure, save_png

        w = self.world
        traj = np.array([[w._pixel(x, y) for x, y in r.trajectory or [(r.x, r.y)]] for r in w.robots])
        title = (f"{self.map_file.stem}: {self.policy_name or 'agents'}, {self.N} robots, "
                 f"{'reached' if self.reached_at is not None else 'not reached'} {self.settings.target:.0%} at "
                 f"{w.t:.0f} simulated s, coverage {w.coverage():.3f}")
        save_png(path, run_figure(self.truth, w.team_map(), traj, np.array([w.own_map(k) for k in range(self.N)]),
                                  w.res, w.origin, title))


def main(args: list[str] | None = None) -> int:
    started = ros.start_node("dmarl_realtime", args, RealtimeWorldNode)
    if isinstance(started, int):
        return started
    node, context, stopper = started
    log = node.get_logger()
    code = ExitCode.OK
    try:
        node.wait_for_agents()
        log.info("every agent is up; the clock runs")
        node.run()
        interrupted = stopper.stopping
        if interrupted:
            log.info(f"interrupted ({stopper.signal_name or 'stop'}) at {node.world.t:.1f} simulated s")
            code = ExitCode.INTERRUPTED
        else:
            log.info(f"done at {node.world.t:.1f} simulated s: {node.end_reason}, coverage "
                     f"{node.world.coverage():.3f}")
        node.publish_status(True, interrupted=interrupted)
        if node.out:
            metrics = node.metrics()
            if interrupted:
                metrics["interrupted"] = {"at_seconds": round(node.world.t, 2), "signal": stopper.signal_name}
            if not write_run_results(node.out, metrics, node.write_picture, log):
                code = ExitCode.RESULT_NOT_WRITTEN
        ros.spin_until(node.executor_, None, 0.3)  # let the final status out
    except TimeoutError as exc:
        log.error(str(exc))
        code = ExitCode.STARTUP_TIMEOUT
    except KeyboardInterrupt:
        log.info(f"interrupted ({stopper.signal_name or 'stop'}) before the run")
        code = ExitCode.INTERRUPTED
    return ros.close_and_exit([node], context, code)


if __name__ == "__main__":
    sys.exit(main())
