"""Record topics to an MCAP file with ROS 2 schemas (ros2msg) and CDR messages, as `ros2 bag` and Foxglove
expect. The file is written under `<name>.part` and renamed when closed (dmarl_msgs_py.fileio.AtomicFile), so a
reader never sees half of it; a recording cut by a crash stays readable up to its last chunk under `.part`."""

import os
from pathlib import Path

from mcap.writer import CompressionType, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from dmarl_msgs_py.fileio import AtomicFile

from .msg import AGENT_ACTION_MSG


def _typestore():
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(AGENT_ACTION_MSG, "dmarl_interfaces/msg/AgentAction"))
    return store


class McapRecorder:
    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._file = AtomicFile(self.path, temp_name=self.path.name + ".part")
        self.partial = self._file.temp
        self._fh = self._file.fh
        # small chunks, flushed as they close: a recording cut by a crash keeps all but its last chunk
        self._writer = Writer(self._fh, compression=CompressionType.ZSTD, chunk_size=256 * 1024)
        self._writer.start(profile="ros2", library="dmarl")
        self._store = _typestore()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.count = 0

    def channel(self, topic: str, ros_type: str) -> int:
        if topic not in self._channels:
            if ros_type not in self._schemas:
                text, _ = self._store.generate_msgdef(ros_type, ros_version=2)
                self._schemas[ros_type] = self._writer.register_schema(ros_type, "ros2msg", text.encode())
            self._channels[topic] = self._writer.register_channel(topic, "cdr", self._schemas[ros_type])
        return self._channels[topic]

    def write(self, topic: str, msg, log_time_ns: int) -> None:
        channel = self.channel(topic, type(msg).ROS_TYPE)
        data = msg.serialize()
        self._writer.add_message(channel, log_time=log_time_ns, data=data, publish_time=log_time_ns,
                                 sequence=self.count)
        self.count += 1
        if self.count % 64 == 0:
            self._fh.flush()

    def close(self) -> Path:
        self._writer.finish()
        return self._file.commit()
