"""Checks of incoming messages, and `Rejections`: the one place a node counts and logs what it refused.

A validator raises ValueError('<kind>: <detail>'); the kind (text before the first colon) is what is counted,
so a flood of one malformed message is one log line and one growing counter."""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Callable
from typing import Any

from geometry_msgs.msg import PoseStamped


def finite_pose(msg: PoseStamped) -> None:
    p, q = msg.pose.position, msg.pose.orientation
    if not all(math.isfinite(v) for v in (p.x, p.y, p.z, q.x, q.y, q.z, q.w)):
        raise ValueError("non-finite pose")


def parse_status(text: str) -> dict:
    """/exploration_status JSON as a dict ({} for anything else)."""
    try:
        status = json.loads(text)
    except (json.JSONDecodeError, RecursionError):
        return {}
    return status if isinstance(status, dict) else {}


class Rejections:
    """Counter of rejected messages by (topic, kind); the first of each kind is logged with its detail."""

    def __init__(self, logger) -> None:
        self.logger = logger
        self.counts: Counter[tuple[str, str]] = Counter()

    def reject(self, topic: str, problem: str, kind: str | None = None) -> None:
        kind = kind or problem.split(":")[0][:60]
        if (topic, kind) not in self.counts:
            self.logger.warning(f"rejected a message on {topic}: {problem} (further ones only counted)")
        self.counts[(topic, kind)] += 1

    def guard(self, topic: str, handler: Callable[[Any], None],
              validate: Callable[[Any], None] | None = None) -> Callable[[Any], None]:
        """A subscription callback: validate, then handle; a ValueError from either rejects the message (counted),
        any other error in the handler is counted as a handler error; nothing escapes into the executor."""

        def callback(msg: Any) -> None:
            try:
                if validate is not None:
                    validate(msg)
                handler(msg)
            except ValueError as exc:
                self.reject(topic, str(exc))
            except Exception as exc:  # a handler bug must not stop the node
                name = type(exc).__name__
                self.reject(topic, f"handler error ({name}: {exc})", f"handler error {name}")

        return callback

    def as_dict(self) -> dict[str, int]:
        return {f"{topic}: {kind}": n for (topic, kind), n in self.counts.items()}
