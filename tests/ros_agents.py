"""Agent nodes inside the test process: a real AgentNode on its own rclpy context, settings as ROS parameters."""

from pathlib import Path

import numpy as np
from rclpy.parameter import Parameter
from ros_domains import fresh_domain

from dmarl_agent.agent_node import AgentNode
from dmarl_msgs_py import ros

MODEL = Path(__file__).resolve().parents[1] / "models" / "case4"


def agent_node(agent_id: int = 0, world: tuple[int, int] | None = (50, 50), **params) -> AgentNode:
    """AgentNode k of models/case4 on a fresh domain; `world` stands in for the /map it would receive."""
    context = ros.init(None, fresh_domain())
    overrides = [Parameter("agent_id", value=agent_id), Parameter("policy", value=str(MODEL))]
    overrides += [Parameter(k, value=v) for k, v in params.items()]
    node = AgentNode(context, parameter_overrides=overrides)
    if world is not None:
        node.fix_world(world)
    return node


def deliver(sub, msg) -> None:
    """Hand `msg` to a subscription's callback as DDS would: serialized when the subscription takes raw bytes."""
    from rclpy.serialization import serialize_message

    sub.callback(serialize_message(msg) if sub.raw else msg)


class Feed:
    """One subscription of a node, fed by the test: `feed.callback(msg)` delivers `msg` (see `deliver`)."""

    def __init__(self, sub) -> None:
        self.sub = sub

    def callback(self, msg) -> None:
        deliver(self.sub, msg)


def close(node: AgentNode) -> None:
    import rclpy

    context = node.context
    node.destroy_node()
    rclpy.shutdown(context=context)


def unknown_map() -> np.ndarray:
    return np.full((50, 50), 2, dtype=np.int8)
