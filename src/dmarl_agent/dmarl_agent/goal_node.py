"""The agent node's goal interface (`dmarl_agent --ros-args -r __ns:=/robot_0 -p interface:=goal -p policy:=NAME
-p agent_id:=0`): the explorer for a robot with SLAM and nav2, asynchronous, a thin node around `GoalExplorer`.

It reads `map` (nav_msgs/OccupancyGrid as slam_toolbox or map_server publish it: any resolution, origin and size,
reliable, transient local or volatile, at any rate) and `pose` (geometry_msgs/PoseStamped in the map's frame: amcl,
or a TF-to-pose relay). At `decision_rate` it decides from the latest of both, never waiting: it publishes
`goal_pose` (PoseStamped, what nav2's bt_navigator takes) whenever its target changes, `frontiers`
(visualization_msgs/MarkerArray: the candidates and the target) and `explore_status` (JSON: state, reason, goal,
counts; latched). A map or pose older than its limit holds the goal and says so; when nothing is left to explore
it says "done" and sends no more goals. With teammates (`peers`: their namespaces) it publishes its global map on
`shared_map` when the policy chooses comm, merges the maps its teammates share, and puts the teammates whose pose
it hears into the policy's transmission map: which robots hear each other is the radio's business.
"""

from __future__ import annotations

import array
import json
import math

import numpy as np
from geometry_msgs.msg import Point, PoseStamped
from nav_msgs.msg import OccupancyGrid
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from std_msgs.msg import String
from visualization_msgs.msg import Marker, MarkerArray

from dmarl_core.cells import FREE, OCCUPIED
from dmarl_core.fileio import check_writable, write_result
from dmarl_msgs_py import ros, topics
from dmarl_msgs_py.exit_codes import ExitCode
from dmarl_msgs_py.params import declare

from .goal_explorer import (
    GOAL_RULES,
    RULE_ALIASES,
    RULE_MODEL,
    CellMap,
    Decision,
    GoalExplorer,
    MapError,
    MapImage,
    cells_of_image,
    check_map_image,
    goal_rule_of,
)
from .model_folder import resolve_model
from .policy import EVAL_MODES, FrontierPolicy, load_policy


class GoalAgentNode(Node):
    def __init__(self, context, stopper: ros.Stopper | None = None, parameter_overrides=None):
        super().__init__("agent", context=context, parameter_overrides=parameter_overrides or [])
        self.stopper = stopper or ros.Stopper()
        declare(self, "interface", "goal", f"which interface the agent node runs, {topics.AGENT_INTERFACES}")
        self.k = declare(self, "agent_id", 0, "index of this robot in the team (its random stream)")
        policy_dir = declare(self, "policy", "", "frontier model name or folder (e.g. case5_mates), or a goal rule: "
                             f"{', '.join((*GOAL_RULES, *RULE_ALIASES))}")
        seed = declare(self, "seed", 0, "seed of the policy's random stream")
        mode = declare(self, "mode", "", f"choice {EVAL_MODES}; empty: the model's eval mode")
        rate = declare(self, "decision_rate", 2.0, "decisions per second (from the latest map and pose)",
                       positive=True)
        map_timeout = declare(self, "map_timeout", 30.0, "seconds after which the map counts as stale and the goal "
                              "is held (0: never; a map_server map that is published once)")
        pose_timeout = declare(self, "pose_timeout", 2.0, "seconds after which the pose counts as stale (0: never)")
        mate_timeout = declare(self, "mate_timeout", 2.0, "seconds a teammate's pose counts as in radio range",
                               positive=True)
        progress_timeout = declare(self, "progress_timeout", 30.0, "seconds without 0.1 m of progress after which "
                                   "a goal is given up (explore_lite's progress_timeout; 0: never)")
        share_in_range = declare(self, "share_in_range", False, "share the map whenever a teammate is in range (a "
                                 "map-merging team), not only when the policy chooses comm")
        peers = declare(self, "peers", "", "teammates' namespaces, comma-separated, e.g. /robot_1,/robot_2")
        self.exit_when_done = declare(self, "exit_when_done", False, "exit (code 0) once nothing is left to explore")
        self.out = declare(self, "out", "", "write this robot's goals, decisions and counters (JSON) here")
        if self.out:
            check_writable(self.out, "parameter out")
        if not policy_dir:
            raise ValueError("parameter policy is required (a frontier model name or folder)")
        if mode and mode not in EVAL_MODES:
            raise ValueError(f"mode must be one of {EVAL_MODES}, got {mode!r}")
        if self.k < 0:
            raise ValueError(f"parameter agent_id must be >= 0, got {self.k}")
        if min(map_timeout, pose_timeout, progress_timeout) < 0:
            raise ValueError("parameters map_timeout, pose_timeout and progress_timeout must be >= 0 (0: never)")
        self.peers = [p.strip().rstrip("/") for p in peers.split(",") if p.strip()]
        for p in self.peers:
            if not p.startswith("/"):
                raise ValueError(f"parameter peers: a teammate's namespace starts with '/', got {p!r}")
        rule = goal_rule_of(policy_dir)  # a goal-publishing baseline on the same candidates
        policy = load_policy(RULE_MODEL if rule else policy_dir, seed=seed, mode=mode or None)
        if not isinstance(policy, FrontierPolicy):
            raise ValueError(f"{policy_dir} chooses primitive moves (one cell a step), which only the lockstep "
                             "simulator can carry out (interface:=step); the goal interface needs a frontier model, "
                             "which chooses targets (e.g. case5_mates)")
        from .frontier_scan import compile_kernels

        compile_kernels()
        self.get_logger().info(f"robot {self.k}: {rule or resolve_model(policy_dir)} on the goal interface, "
                               f"{rate:g} decisions/s, teammates {self.peers or 'none'}")
        self.explorer = GoalExplorer(policy, self.k, map_timeout, pose_timeout, mate_timeout, rule=rule,
                                     progress_timeout=progress_timeout, share_in_range=share_in_range)
        self.frame = "map"
        self.map_key: tuple | None = None
        self.state = ""
        self.done = False
        self.goals: list[dict] = []
        self.decision_seconds: list[float] = []
        from dmarl_msgs_py.validate import Rejections

        self.rejections = Rejections(self.get_logger())
        goal = topics.GOAL_TOPICS
        self.goal_pub = self.create_publisher(PoseStamped, goal["goal_pose"].name, goal["goal_pose"].qos)
        self.marker_pub = self.create_publisher(MarkerArray, goal["frontiers"].name, goal["frontiers"].qos)
        self.shared_pub = self.create_publisher(OccupancyGrid, goal["shared_map"].name, goal["shared_map"].qos)
        self.status_pub = self.create_publisher(String, goal["explore_status"].name, goal["explore_status"].qos)
        latched = goal["map"].qos
        live = QoSProfile(depth=1, reliability=latched.reliability, durability=DurabilityPolicy.VOLATILE)
        for profile in (latched, live):  # a transient-local reader would not match a volatile SLAM publisher
            self._subscribe(OccupancyGrid, goal["map"].name, self._on_map, profile)
        self._subscribe(PoseStamped, goal["pose"].name, self._on_pose, goal["pose"].qos)
        for j, peer in enumerate(self.peers):
            self._subscribe(OccupancyGrid, f"{peer}/{goal['shared_map'].name}",
                            lambda m, j=j: self._on_shared(j, m), goal["shared_map"].qos)
            self._subscribe(PoseStamped, f"{peer}/{goal['pose'].name}", lambda m, j=j: self._on_mate(j, m),
                            goal["pose"].qos)
        self.timer = self.create_timer(1.0 / rate, self._decide)
        self.executor_ = ros.executor_for(self)
        self.started = self._now()

    def _subscribe(self, msg_type, name: str, handler, profile) -> None:
        self.create_subscription(msg_type, name, self.rejections.guard(name, handler), profile)

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    # ------------------------------------------------------------------ inputs

    def _on_map(self, msg: OccupancyGrid) -> None:
        info = msg.info
        q = info.origin.orientation
        yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
        origin = (info.origin.position.x, info.origin.position.y, yaw)
        key = (msg.header.stamp.sec, msg.header.stamp.nanosec, info.width, info.height, origin, len(msg.data))
        if key == self.map_key:
            return  # the same map through the other of the two subscriptions
        try:
            check_map_image(info.width, info.height, info.resolution, origin, len(msg.data))
            values = np.frombuffer(msg.data, dtype=np.int8).reshape(info.height, info.width)
            self.explorer.set_map(MapImage(values, float(info.resolution), origin[:2], msg.header.frame_id or "map"),
                                  self._now())
        except MapError as exc:
            raise ValueError(f"cannot use this map: {exc}") from None
        self.map_key, self.frame = key, msg.header.frame_id or "map"

    def _on_pose(self, msg: PoseStamped) -> None:
        if msg.header.frame_id and msg.header.frame_id != self.frame:
            raise ValueError(f"pose in frame {msg.header.frame_id!r}, the map is in {self.frame!r}")
        try:
            self.explorer.set_pose(msg.pose.position.x, msg.pose.position.y, self._now())
        except MapError as exc:
            raise ValueError(str(exc)) from None

    def _on_mate(self, j: int, msg: PoseStamped) -> None:
        self.explorer.hear_mate(j, msg.pose.position.x, msg.pose.position.y, self._now())

    def _on_shared(self, j: int, msg: OccupancyGrid) -> None:
        info = msg.info
        origin = (info.origin.position.x, info.origin.position.y, 0.0)
        try:
            check_map_image(info.width, info.height, info.resolution, origin, len(msg.data))
            values = np.frombuffer(msg.data, dtype=np.int8).reshape(info.height, info.width)
            cells = cells_of_image(MapImage(values, float(info.resolution), origin[:2]), self.explorer.cell)
        except MapError as exc:
            raise ValueError(f"cannot use a teammate's map: {exc}") from None
        self.explorer.add_shared(j, cells)

    # ------------------------------------------------------------------ deciding

    def _decide(self) -> None:
        if self.done:
            return
        try:
            decision = self.explorer.decide(self._now())
        except MapError as exc:
            decision = Decision("blocked", str(exc), self.explorer.goal)
        self.decision_seconds.append(decision.seconds)
        stamp = self.get_clock().now().to_msg()
        if decision.goal_changed and decision.goal is not None:
            self._publish_goal(decision.goal, stamp)
        if decision.share:
            self._share(stamp)
        if decision.state in ("exploring", "done"):
            self._publish_markers(decision, stamp)
        if decision.state != self.state or decision.goal_changed:
            if decision.state != self.state and decision.state != "exploring":
                self.get_logger().info(f"{decision.state}: {decision.reason}")
            self.state = decision.state
            self.status_pub.publish(String(data=json.dumps(self._status(decision))))
        if decision.state == "done":
            self.done = True

    def _publish_goal(self, goal: tuple[float, float], stamp) -> None:
        msg = PoseStamped()
        msg.header.stamp, msg.header.frame_id = stamp, self.frame
        msg.pose.position.x, msg.pose.position.y = goal
        here = self.explorer.pose or goal
        yaw = math.atan2(goal[1] - here[1], goal[0] - here[0])  # facing the way it goes
        msg.pose.orientation.z, msg.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
        self.goal_pub.publish(msg)
        self.goals.append({"t": round(self._now() - self.started, 3), "x": goal[0], "y": goal[1]})

    def _share(self, stamp) -> None:
        shared = self.explorer.shareable()
        if shared is None:
            return
        self.shared_pub.publish(cellmap_to_msg(shared, self.explorer.cell, stamp, self.frame))

    def _publish_markers(self, decision: Decision, stamp) -> None:
        points = Marker()
        points.header.stamp, points.header.frame_id = stamp, self.frame
        points.ns, points.id, points.type, points.action = "candidates", 0, Marker.SPHERE_LIST, Marker.ADD
        points.scale.x = points.scale.y = points.scale.z = 0.2
        points.color.r, points.color.g, points.color.b, points.color.a = 0.2, 0.6, 1.0, 0.9
        points.pose.orientation.w = 1.0
        points.points = [Point(x=x, y=y, z=0.0) for x, y in decision.candidates]
        target = Marker()
        target.header = points.header
        target.ns, target.id, target.type = "target", 1, Marker.SPHERE
        target.action = Marker.ADD if decision.goal is not None else Marker.DELETE
        target.scale.x = target.scale.y = target.scale.z = 0.4
        target.color.r, target.color.g, target.color.b, target.color.a = 1.0, 0.3, 0.1, 1.0
        target.pose.orientation.w = 1.0
        if decision.goal is not None:
            target.pose.position.x, target.pose.position.y = decision.goal
        self.marker_pub.publish(MarkerArray(markers=[points, target]))

    def _status(self, decision: Decision) -> dict:
        return {"state": decision.state, "reason": decision.reason, "goal": decision.goal,
                "goals": len(self.goals), "counts": self.explorer.counts}

    # ------------------------------------------------------------------ the node's life

    def run(self) -> int:
        while not self.stopper.stopping and not (self.exit_when_done and self.done):
            self.executor_.spin_once(timeout_sec=0.05)
        return ExitCode.OK if not self.stopper.stopping else ExitCode.INTERRUPTED

    def result(self) -> dict:
        seconds = np.array(self.decision_seconds or [0.0])
        return {"agent": self.k, "interface": "goal", "state": self.state, "goals": self.goals,
                "counts": self.explorer.counts, "rejected": self.rejections.as_dict(),
                "decision_seconds": {"mean": float(seconds.mean()), "p95": float(np.percentile(seconds, 95)),
                                     "max": float(seconds.max()), "count": len(self.decision_seconds)},
                "max_rss_mib": ros.max_rss_mib(), "cpu_seconds": ros.cpu_seconds()}

    def write_result(self) -> bool:
        if not self.out:
            return True
        return write_result(self.out, self.result(), self.get_logger().error, "this robot's goals and counters")


def cellmap_to_msg(shared: CellMap, cell: float, stamp, frame: str) -> OccupancyGrid:
    """A map on the policy's lattice as an OccupancyGrid (0 free, 100 occupied, -1 unknown), origin at its corner."""
    msg = OccupancyGrid()
    msg.header.stamp, msg.header.frame_id = stamp, frame
    h, w = shared.cells.shape
    msg.info.resolution, msg.info.height, msg.info.width = float(cell), h, w
    msg.info.origin.position.x, msg.info.origin.position.y = shared.corner[1] * cell, shared.corner[0] * cell
    msg.info.origin.orientation.w = 1.0
    wire = np.where(shared.cells == FREE, 0, np.where(shared.cells == OCCUPIED, 100, -1)).astype(np.int8)
    msg.data = array.array("b", wire.tobytes())
    return msg


def interface_of(context) -> str:
    """The `interface` parameter the node named "agent" is started with (command line or params file), read before
    the node of that interface is made."""
    probe = Node("agent", context=context, automatically_declare_parameters_from_overrides=True)
    try:
        value = probe.get_parameter("interface").value if probe.has_parameter("interface") else "step"
    finally:
        probe.destroy_node()
    if value not in topics.AGENT_INTERFACES:
        raise ValueError(f"parameter interface must be one of {topics.AGENT_INTERFACES}, got {value!r}")
    return value
