"""Validators for subscriptions: raise ValueError('<kind>: <detail>') so the runtime counts by kind."""

import json
import math

from .msg import AgentAction, PoseStamped


def finite_pose(msg: PoseStamped) -> None:
    p, q = msg.pose.position, msg.pose.orientation
    if not all(math.isfinite(v) for v in (p.x, p.y, p.z, q.x, q.y, q.z, q.w)):
        raise ValueError("non-finite pose")


def agent_action(expected_agent: int):
    """A validator for /agent_<k>/action: the right sender id and an action in 0..9."""

    def check(msg: AgentAction) -> None:
        if msg.agent_id != expected_agent:
            raise ValueError(f"wrong agent id: {msg.agent_id} on agent {expected_agent}'s topic")
        if msg.action > 9:
            raise ValueError(f"action out of range: {msg.action}")

    return check


def parse_status(text: str) -> dict:
    """/exploration_status JSON as a dict ({} for anything else)."""
    try:
        status = json.loads(text)
    except (json.JSONDecodeError, RecursionError):
        return {}
    return status if isinstance(status, dict) else {}
