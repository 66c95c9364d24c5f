"""Topic names of the deployment (DESIGN.md, "Topics") and the action message. Every message carries its step.

An action is a std_msgs/Int32MultiArray whose layout names its three entries: [step, agent, action]. Step -1
is the start-up "ready" of an agent. The simulator tells each agent that chose `comm` at step t who its
partners are (the agents within r_c that chose `comm` too): an Int32MultiArray [step, partner, ...] with layout
labels (step, partners). (Standard types: a custom interface does not build from these wheels.)
"""

from __future__ import annotations

from std_msgs.msg import Int32MultiArray, MultiArrayDimension

MAP = "/map"  # ground truth, map QoS, for viewers
STATUS = "/exploration_status"  # std_msgs/String JSON {step, coverage, done, absent, ...}, map QoS
CLOCK = "/clock"  # rosgraph_msgs/Clock, simulation time
READY_STEP = -1  # the step of an agent's start-up "ready"
ACTION_FIELDS = ("step", "agent", "action")


def agent_ns(k: int) -> str:
    return f"/agent_{k}"


def local_map(k: int) -> str:
    return f"{agent_ns(k)}/local_map"


def transmission_map(k: int) -> str:
    return f"{agent_ns(k)}/transmission_map"


def pose(k: int) -> str:
    return f"{agent_ns(k)}/pose"


def action(k: int) -> str:
    return f"{agent_ns(k)}/action"


def global_map(k: int) -> str:
    return f"{agent_ns(k)}/global_map"


def comm_partners(k: int) -> str:
    return f"{agent_ns(k)}/comm_partners"


def agent_topics(k: int) -> dict[str, str]:
    """Every per-agent topic name of agent k, by kind."""
    return {"local_map": local_map(k), "transmission_map": transmission_map(k), "pose": pose(k),
            "action": action(k), "global_map": global_map(k), "comm_partners": comm_partners(k)}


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
