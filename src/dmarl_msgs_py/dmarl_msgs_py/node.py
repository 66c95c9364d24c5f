"""A small ROS 2-style node runtime over Cyclone DDS (no rclpy).

One participant per node (loopback-only by default, `dmarl_msgs_py.dds`), publishers and subscriptions with
named QoS profiles and the type hash in USER_DATA, timers, a wait-set spin loop (no busy waiting), clean
shutdown on SIGINT/SIGTERM, logging that names the node, and `ros_discovery_info` so `ros2 node list` sees it.

A subscription decodes each sample on its own: a sample that fails to decode or to validate is rejected,
counted per (topic, problem) and logged once per problem; the node keeps running.
"""

import logging
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from cyclonedds._clayer import ddspy_take
from cyclonedds.core import GuardCondition, InstanceState, ReadCondition, SampleState, ViewState, WaitSet
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from .dds import make_participant
from .msg import Gid, NodeEntitiesInfo, ParticipantEntitiesInfo
from .qos import dds_topic, profile, resolve_topic
from .typehash import user_data

_ANY = SampleState.Any | ViewState.Any | InstanceState.Any


def node_logger(name: str) -> logging.Logger:
    logger = logging.getLogger(f"dmarl.{name}")
    if not logger.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter(f"[%(levelname)s] [{name}] %(message)s"))
        logger.addHandler(handler)
        logger.setLevel(logging.INFO)
        logger.propagate = False
    return logger


def _gid(entity) -> Gid:
    return Gid(list(entity.guid.bytes))


class Publisher:
    def __init__(self, node: "Node", msg_type: type, topic: str, qos: str):
        self.topic = topic
        self.msg_type = msg_type
        self.writer = DataWriter(node.participant, node._topic(msg_type, topic), qos=profile(qos, user_data(msg_type)))

    def publish(self, msg: Any) -> None:
        self.writer.write(msg)

    def matched(self) -> int:
        return len(self.writer.get_matched_subscriptions())


class Subscription:
    def __init__(
        self,
        node: "Node",
        msg_type: type,
        topic: str,
        callback: Callable[[Any], None],
        qos: str,
        validate: Callable[[Any], None] | None,
    ):
        self.node = node
        self.topic = topic
        self.msg_type = msg_type
        self.callback = callback
        self.validate = validate
        self.reader = DataReader(node.participant, node._topic(msg_type, topic), qos=profile(qos, user_data(msg_type)))
        self.condition = ReadCondition(self.reader, _ANY)
        self.rejected: Counter[str] = Counter()

    def dispatch(self, limit: int = 256) -> int:
        """Take what is waiting; decode, validate and hand each sample to the callback."""
        taken = ddspy_take(self.reader._ref, _ANY, limit)
        if isinstance(taken, int):
            self.node.logger.error(f"{self.topic}: take failed with DDS code {taken}")
            return 0
        for data, info in taken:
            if info.valid_data:  # others are disposal notices
                self.handle(data)
        return len(taken)

    def handle(self, data: bytes) -> bool:
        """Decode, validate and deliver one serialized sample; False (counted, logged once) if rejected."""
        try:
            msg = self.msg_type.deserialize(data)
        except Exception as exc:  # malformed bytes from a foreign writer
            self._reject(f"undecodable sample ({type(exc).__name__}: {exc})", kind="undecodable")
            return False
        if self.validate is not None:
            try:
                self.validate(msg)
            except ValueError as exc:
                self._reject(str(exc), kind=str(exc).split(":")[0][:60])
                return False
        try:
            self.callback(msg)
        except Exception as exc:  # a handler bug must not stop the node; it is counted and logged once
            self._reject(f"handler error ({type(exc).__name__}: {exc})", kind=f"handler error {type(exc).__name__}")
            return False
        return True

    def _reject(self, problem: str, kind: str) -> None:
        first = kind not in self.rejected
        self.rejected[kind] += 1
        self.node.rejected[(self.topic, kind)] += 1
        if first:
            self.node.logger.warning(f"rejected a sample on {self.topic}: {problem} (further ones only counted)")


class Timer:
    def __init__(self, period_s: float, callback: Callable[[], None]):
        if period_s <= 0:
            raise ValueError(f"timer period must be positive, got {period_s}")
        self.period = period_s
        self.callback = callback
        self.next_due = time.monotonic() + period_s
        self.cancelled = False

    def cancel(self) -> None:
        self.cancelled = True


class Node:
    """A ROS 2-style node: `create_publisher`, `create_subscription`, `create_timer`, `spin`."""

    def __init__(self, name: str, namespace: str = "/", domain_id: int | None = None,
                 discovery_range: str | None = None):
        if not name or not name.replace("_", "a").isalnum():
            raise ValueError(f"node name must be alphanumeric with underscores, got {name!r}")
        self.name = name
        self.namespace = "/" + namespace.strip("/") if namespace.strip("/") else "/"
        self.logger = node_logger(name if self.namespace == "/" else f"{self.namespace.strip('/')}.{name}")
        self.participant = make_participant(domain_id, discovery_range)
        self._topics: dict[str, Topic] = {}
        self.publishers: list[Publisher] = []
        self.subscriptions: list[Subscription] = []
        self.timers: list[Timer] = []
        self.rejected: Counter[tuple[str, str]] = Counter()
        self._waitset = WaitSet(self.participant)
        self._guard = GuardCondition(self.participant)
        self._waitset.attach(self._guard)
        self._stop = threading.Event()
        self._discovery = DataWriter(
            self.participant,
            Topic(self.participant, "ros_discovery_info", ParticipantEntitiesInfo),
            qos=profile("map", user_data(ParticipantEntitiesInfo)),
        )
        self._announce()

    # ------------------------------------------------------------- entities

    def _topic(self, msg_type: type, full_name: str) -> Topic:
        dds_name = dds_topic(full_name)
        topic = self._topics.get(dds_name)
        if topic is None:
            topic = self._topics[dds_name] = Topic(self.participant, dds_name, msg_type)
        elif topic.data_type is not msg_type:
            raise ValueError(f"{full_name} already has type {topic.data_type.ROS_TYPE}, not {msg_type.ROS_TYPE}")
        return topic

    def resolve(self, topic: str) -> str:
        return resolve_topic(topic, self.namespace)

    def create_publisher(self, msg_type: type, topic: str, qos: str = "default") -> Publisher:
        pub = Publisher(self, msg_type, self.resolve(topic), qos)
        self.publishers.append(pub)
        self._announce()
        return pub

    def create_subscription(self, msg_type: type, topic: str, callback: Callable[[Any], None], qos: str = "default",
                            validate: Callable[[Any], None] | None = None) -> Subscription:
        sub = Subscription(self, msg_type, self.resolve(topic), callback, qos, validate)
        self.subscriptions.append(sub)
        self._waitset.attach(sub.condition)
        self._announce()
        return sub

    def create_timer(self, period_s: float, callback: Callable[[], None]) -> Timer:
        timer = Timer(period_s, callback)
        self.timers.append(timer)
        return timer

    def _announce(self) -> None:
        info = NodeEntitiesInfo(
            node_namespace=self.namespace,
            node_name=self.name,
            reader_gid_seq=[_gid(s.reader) for s in self.subscriptions],
            writer_gid_seq=[_gid(p.writer) for p in self.publishers],
        )
        self._discovery.write(ParticipantEntitiesInfo(gid=_gid(self.participant), node_entities_info_seq=[info]))

    # ------------------------------------------------------------- spinning

    def spin_once(self, timeout_s: float = 0.1) -> None:
        """Wait (without busy looping) for data, a due timer or shutdown, then run what is ready."""
        now = time.monotonic()
        live = [t for t in self.timers if not t.cancelled]
        wait = timeout_s
        if live:
            wait = max(0.0, min(wait, min(t.next_due for t in live) - now))
        if wait > 0:
            self._waitset.wait(duration(seconds=wait))
        for sub in self.subscriptions:
            sub.dispatch()
        now = time.monotonic()
        for t in live:
            if not t.cancelled and now >= t.next_due:
                t.next_due = max(t.next_due + t.period, now)  # skip missed periods instead of bursting
                t.callback()

    def spin(self, until: Callable[[], bool] | None = None, timeout_s: float | None = None) -> None:
        """Spin until shutdown(), `until()` is true, or `timeout_s` passes."""
        end = None if timeout_s is None else time.monotonic() + timeout_s
        while not self._stop.is_set() and not (until is not None and until()):
            if end is not None and time.monotonic() >= end:
                break
            self.spin_once(0.1 if end is None else max(0.0, min(0.1, end - time.monotonic())))

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def shutdown(self, reason: str = "") -> None:
        if not self._stop.is_set():
            if reason:
                self.logger.info(f"shutting down: {reason}")
            self._stop.set()
            self._guard.set(True)

    def install_signal_handlers(self) -> None:
        """SIGINT and SIGTERM ask the spin loop to stop (call from the main thread)."""

        def handler(signum, _frame):
            self.shutdown(signal.Signals(signum).name)

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)

    def close(self) -> None:
        """Delete the participant and everything it owns."""
        self.shutdown()
        self.subscriptions.clear()
        self.publishers.clear()
        del self._discovery, self._waitset, self._guard
        self._topics.clear()
        self.participant = None
