"""The launcher's own node: it follows /exploration_status (and, on hosts, the actions) for the run's progress
and end, and with --record writes every topic of the run to a rosbag2 MCAP bag."""

from __future__ import annotations

import time
from functools import partial
from pathlib import Path

from dmarl_core.config import MAX_MAP_CELLS
from dmarl_msgs_py import qos, ros, topics
from dmarl_msgs_py.validate import parse_status


class Watcher:
    """The launcher's node: /exploration_status for progress and, with a recording, every topic of the run."""

    def __init__(self, context, num_agents: int, record: Path | None,
                 recorded: list[tuple[str, topics.Topic]] | None = None, max_message_bytes: int | None = None):
        from rclpy.node import Node
        from std_msgs.msg import String

        self.node = Node("dmarl_launch", context=context)
        self.status: dict = {}
        self.recorded = 0
        self.acted: dict[str, int] = {}
        self.recorder = None
        self.node.create_subscription(String, topics.STATUS, self._on_status, qos.MAP)
        if record is not None:
            from dmarl_bringup.record import BagRecorder

            # no node of a run sends more than its largest map (at most MAX_MAP_CELLS cells, one byte each)
            bound = max_message_bytes or MAX_MAP_CELLS + (64 << 10)
            self.recorder = BagRecorder(record, max_message_bytes=bound)
            # every topic of the run (the lockstep run's by default), from the one table, and every node's log lines
            run = topics.run_topics(num_agents) if recorded is None else recorded
            for name, topic in [*run, (topics.ROSOUT.name, topics.ROSOUT)]:
                depth = topic.qos if topic.qos in (qos.MAP, qos.ROSOUT) else qos.RECORD
                self.node.create_subscription(topic.msg_type, name, partial(self._record, name), depth, raw=True)
                own = [i for i in self.node.get_subscriptions_info_by_topic(name) if i.node_name == "dmarl_launch"]
                self.recorder.add_channel(name, topic.ros_type, topic.qos, str(own[0].topic_type_hash) if own else "")
        self.executor = ros.executor_for(self.node)

    def get_logger(self):
        return self.node.get_logger()

    def follow_actions(self, num_agents: int) -> None:
        """The newest step each agent acted on (`acted`), from its action topic."""
        action = topics.AGENT_TOPICS["action"]

        def on_action(name: str, msg) -> None:
            try:
                step = topics.parse_action(msg)[0]
            except ValueError:
                return
            self.acted[name] = max(self.acted.get(name, -1), step)

        for k in range(num_agents):
            self.node.create_subscription(action.msg_type, action.full_name(k), partial(on_action, f"agent_{k}"),
                                          action.qos)

    def _on_status(self, msg) -> None:
        status = parse_status(msg.data)
        if isinstance(status.get("step"), int):
            self.status = status

    @property
    def recording_refused(self) -> dict[str, int]:
        """{topic: messages} not recorded: larger than any node of the run sends."""
        return dict(self.recorder.refused) if self.recorder is not None else {}

    @property
    def recording_cut(self) -> str:
        """Why the recording stopped before the end ('' if it did not)."""
        return self.recorder.cut if self.recorder is not None else ""

    def _record(self, topic: str, data: bytes) -> None:
        if self.recorder is not None and self.recorder.write(topic, data, time.time_ns()):
            self.recorded += 1

    def close(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
            if self.recorder.cut:
                self.get_logger().error(self.recorder.cut)
        self.node.destroy_node()
