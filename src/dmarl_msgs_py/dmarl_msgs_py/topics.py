"""Topic names of the deployment (DESIGN.md, "Topics") and the action message. Every message carries its step.

An action is a std_msgs/Int32MultiArray whose layout names its three entries: [step, agent, action]. Step -1
is the start-up "ready" of an agent. The simulator tells each agent that chose `comm` at step t who its
partners are (the agents within r_c that chose `comm` too): an Int32MultiArray [step, partner, ...] with layout
labels (step, partners). (Standard types: a custom interface does not build from these wheels.)
"""

from __future__ import annotations

from dataclasses import dataclass

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid
from rcl_interfaces.msg import Log
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Int32MultiArray, MultiArrayDimension, String
from visualization_msgs.msg import MarkerArray

from . import qos

MAP = "/map"  # ground truth, map QoS, for viewers
STATUS = "/exploration_status"  # std_msgs/String JSON {step, coverage, done, absent, ...}, map QoS
CLOCK = "/clock"  # rosgraph_msgs/Clock, simulation time
SIMULATOR, AGENT = "simulator", "agent"  # who publishes a topic


@dataclass(frozen=True)
class Topic:
    """One topic of the deployment: name, message type, QoS, who publishes it. A per-agent topic's `name` is
    relative to /agent_<k> (`full_name(k)`); `observation`: part of the simulator's per-step observation, which an
    agent needs whole before it decides."""

    name: str
    msg_type: type
    qos: QoSProfile
    publisher: str
    observation: bool = False
    reader_depth: int | None = None  # a reader's queue, where it must be deeper than the writer's

    @property
    def reader_qos(self) -> QoSProfile:
        """The QoS a subscriber of this topic uses: the topic's, with `reader_depth` where one is set."""
        if self.reader_depth is None:
            return self.qos
        return QoSProfile(depth=self.reader_depth, reliability=self.qos.reliability,
                          durability=self.qos.durability, history=self.qos.history)

    def full_name(self, k: int | None = None) -> str:
        return self.name if k is None else f"{agent_ns(k)}/{self.name}"

    @property
    def ros_type(self) -> str:
        """The ROS type name, e.g. nav_msgs/msg/OccupancyGrid."""
        return self.msg_type.__module__.split(".")[0] + "/msg/" + self.msg_type.__name__


WORLD_TOPICS = {  # the run's shared topics, all the simulator's, by name
    MAP: Topic(MAP, OccupancyGrid, qos.MAP, SIMULATOR),
    # latched for late joiners (depth 1 at the writer); a reader keeps a few, so that an outsider's status does
    # not push the simulator's heartbeat out at once (bounded: a String has no size limit)
    STATUS: Topic(STATUS, String, qos.MAP, SIMULATOR, reader_depth=qos.STEP_DATA.depth),
    CLOCK: Topic(CLOCK, Clock, qos.CLOCK, SIMULATOR),
}
ROSOUT = Topic("/rosout", Log, qos.ROSOUT, "every node")  # log lines (rcl_interfaces/Log): recorded, not read
AGENT_TOPICS = {  # kind -> the topic of each agent, in /agent_<k>
    "local_map": Topic("local_map", OccupancyGrid, qos.STEP_DATA, SIMULATOR, observation=True),
    "transmission_map": Topic("transmission_map", OccupancyGrid, qos.STEP_DATA, SIMULATOR, observation=True),
    "pose": Topic("pose", PoseStamped, qos.STEP_DATA, SIMULATOR, observation=True),
    "comm_partners": Topic("comm_partners", Int32MultiArray, qos.DEFAULT, SIMULATOR),
    "action": Topic("action", Int32MultiArray, qos.DEFAULT, AGENT),
    "global_map": Topic("global_map", OccupancyGrid, qos.STEP_DATA, AGENT),
}
OBSERVATION = tuple(kind for kind, t in AGENT_TOPICS.items() if t.observation)  # what one step's observation is
ROBOT = "the robot"  # SLAM, localisation, nav2: what publishes a robot's map and pose on the goal interface
# the goal interface (`dmarl_agent --ros-args -p interface:=goal`): names relative to the robot's namespace (e.g.
# /robot_0/map); a teammate's shared_map and pose are heard in its own namespace (the `peers` parameter)
GOAL_TOPICS = {
    "map": Topic("map", OccupancyGrid, qos.MAP, ROBOT),  # also read volatile: slam_toolbox and map_server latch it
    "pose": Topic("pose", PoseStamped, qos.STEP_DATA, ROBOT),
    "goal_pose": Topic("goal_pose", PoseStamped, qos.DEFAULT, AGENT),  # what nav2's bt_navigator takes
    "frontiers": Topic("frontiers", MarkerArray, qos.DEFAULT, AGENT),  # candidates and the target, for RViz
    "shared_map": Topic("shared_map", OccupancyGrid, qos.MAP, AGENT),  # its global map at the policy's cells
    "explore_status": Topic("explore_status", String, qos.MAP, AGENT),  # JSON {state, reason, goal, counts}
}


def run_topics(num_agents: int) -> list[tuple[str, Topic]]:
    """(full name, topic) of every topic of a run of `num_agents` agents: what a recorder subscribes to."""
    return [(t.full_name(), t) for t in WORLD_TOPICS.values()] + [
        (t.full_name(k), t) for k in range(num_agents) for t in AGENT_TOPICS.values()]
READY_STEP = -1  # the step of an agent's start-up "ready"
ACTION_FIELDS = ("step", "agent", "action")


def agent_ns(k: int) -> str:
    return f"/agent_{k}"


# the agent node's interfaces: the lockstep simulator's (AGENT_TOPICS), a robot's (GOAL_TOPICS)
AGENT_INTERFACES = ("step", "goal")


def robot_ns(k: int) -> str:
    """The namespace of robot k on the goal interface (its map, pose, goal_pose, ...)."""
    return f"/robot_{k}"


def radio_ns(listener: int, speaker: int) -> str:
    """In the real-time world (`dmarl launch --realtime`), what robot `listener` hears of robot `speaker` over the
    radio: the world relays the speaker's pose and shared_map here only while the two are within r_c (the
    listener's `peers` name these namespaces instead of the speakers' own)."""
    return f"/radio/robot_{listener}/robot_{speaker}"


def realtime_topics(num_agents: int) -> list[tuple[str, Topic]]:
    """(full name, topic) of every topic of a real-time world's run: what a recorder subscribes to."""
    out = [(CLOCK, WORLD_TOPICS[CLOCK]), (STATUS, WORLD_TOPICS[STATUS])]
    for k in range(num_agents):
        out += [(f"{robot_ns(k)}/{t.name}", t) for t in GOAL_TOPICS.values()]
        out += [(f"{radio_ns(k, j)}/{GOAL_TOPICS[kind].name}", GOAL_TOPICS[kind])
                for j in range(num_agents) if j != k for kind in ("pose", "shared_map")]
    return out


def local_map(k: int) -> str:
    return AGENT_TOPICS["local_map"].full_name(k)


def transmission_map(k: int) -> str:
    return AGENT_TOPICS["transmission_map"].full_name(k)


def pose(k: int) -> str:
    return AGENT_TOPICS["pose"].full_name(k)


def action(k: int) -> str:
    return AGENT_TOPICS["action"].full_name(k)


def global_map(k: int) -> str:
    return AGENT_TOPICS["global_map"].full_name(k)


def comm_partners(k: int) -> str:
    return AGENT_TOPICS["comm_partners"].full_name(k)


def agent_topics(k: int) -> dict[str, str]:
    """Every per-agent topic name of agent k, by kind."""
    return {kind: t.full_name(k) for kind, t in AGENT_TOPICS.items()}


def action_msg(step: int, agent: int, act: int) -> Int32MultiArray:
    msg = Int32MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=name, size=1, stride=1) for name in ACTION_FIELDS]
    msg.data = [int(step), int(agent), int(act)]
    return msg


def parse_action(msg: Int32MultiArray) -> tuple[int, int, int]:
    """(step, agent, action); ValueError('bad action: ...') when the message is not an action."""
    labels = tuple(d.label for d in msg.layout.dim)
    if labels != ACTION_FIELDS or len(msg.data) != 3:
        raise ValueError(f"bad action: expected labels {ACTION_FIELDS} and 3 values, got {labels} / {len(msg.data)}")
    step, agent, act = (int(v) for v in msg.data)
    return step, agent, act


def partners_msg(step: int, partners: list[int]) -> Int32MultiArray:
    msg = Int32MultiArray()
    msg.layout.dim = [MultiArrayDimension(label="step", size=1, stride=1 + len(partners)),
                      MultiArrayDimension(label="partners", size=len(partners), stride=1)]
    msg.data = [int(step), *map(int, partners)]
    return msg


def parse_partners(msg: Int32MultiArray, num_agents: int) -> tuple[int, list[int]]:
    """(step, partners); ValueError('bad partners: ...') when the message is not a partner list."""
    labels = tuple(d.label for d in msg.layout.dim)
    if labels != ("step", "partners") or len(msg.data) < 1:
        raise ValueError(f"bad partners: expected labels ('step', 'partners'), got {labels}")
    step, *partners = (int(v) for v in msg.data)
    if len(set(partners)) != len(partners) or not all(0 <= j < num_agents for j in partners):
        raise ValueError(f"bad partners: {partners} for {num_agents} agents")
    return step, partners
