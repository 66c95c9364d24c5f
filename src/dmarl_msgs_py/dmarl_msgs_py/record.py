"""Record topics to an MCAP file as rosbag2's MCAP storage does: `ros2msg` schemas, `cdr` channels whose metadata
carries `offered_qos_profiles` (so a replayed /map is latched again) and `topic_type_hash`, messages as the CDR
bytes rclpy received (raw subscriptions) or `rclpy.serialization` produced.

The file is written under `<name>.part` and renamed when closed (dmarl_msgs_py.fileio.AtomicFile), so a reader
never sees half of it; a recording cut by a crash stays readable up to its last chunk under `.part`."""

from __future__ import annotations

import os
from pathlib import Path

from mcap.writer import CompressionType, Writer
from rclpy.qos import QoSProfile

from dmarl_msgs_py.fileio import AtomicFile

from .qos import rosbag2_yaml


def message_definition(ros_type: str) -> str:
    """The `ros2msg` schema text (the type and every type it uses) of a standard message type."""
    from rosbags.typesys import Stores, get_typestore

    text, _ = get_typestore(Stores.ROS2_JAZZY).generate_msgdef(ros_type, ros_version=2)
    return text


class McapRecorder:
    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if self.path.is_dir():
            raise ValueError(f"--record {self.path} is a folder; name the .mcap file to write")
        self._file = AtomicFile(self.path, temp_name=self.path.name + ".part")
        self.partial = self._file.temp
        self._fh = self._file.fh
        # small chunks, flushed as they close: a recording cut by a crash keeps all but its last chunk
        self._writer = Writer(self._fh, compression=CompressionType.ZSTD, chunk_size=256 * 1024)
        self._writer.start(profile="ros2", library="dmarl")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.count = 0
        self.cut = ""  # why the recording stopped early, if it did

    def add_channel(self, topic: str, ros_type: str, qos: QoSProfile, type_hash: str) -> int:
        """Register a topic once (schema shared by type)."""
        if topic not in self._channels:
            if ros_type not in self._schemas:
                self._schemas[ros_type] = self._writer.register_schema(ros_type, "ros2msg",
                                                                       message_definition(ros_type).encode())
            self._channels[topic] = self._writer.register_channel(
                topic, "cdr", self._schemas[ros_type],
                metadata={"offered_qos_profiles": rosbag2_yaml(qos), "topic_type_hash": type_hash})
        return self._channels[topic]

    def write(self, topic: str, data: bytes, log_time_ns: int) -> bool:
        """Add one message; False once the recording is cut (a write failed: a full disk), after which the
        messages are dropped and the run goes on."""
        if self.cut:
            return False
        try:
            self._writer.add_message(self._channels[topic], log_time=log_time_ns, data=bytes(data),
                                     publish_time=log_time_ns, sequence=self.count)
            self.count += 1
            if self.count % 64 == 0:
                self._fh.flush()
        except OSError as exc:
            self._cut(exc)
            return False
        return True

    def _cut(self, exc: OSError) -> None:
        self.cut = (f"the recording was cut after {self.count} messages ({exc.strerror or exc}): {self.partial} "
                    f"keeps its finished chunks; `dmarl recording finish {self.partial}` makes it a complete MCAP")
        self._file.abort(keep_temp=True)

    def close(self) -> Path | None:
        """Finish the file: the complete MCAP's path, or None if the recording was cut (see `cut`)."""
        if not self.cut:
            try:
                self._writer.finish()
                return self._file.commit()
            except OSError as exc:
                self._cut(exc)
        return None


def finish_partial(partial: str | os.PathLike, out: str | os.PathLike | None = None) -> tuple[Path, int]:
    """A recording cut by a crash (`run.mcap.part`, readable only as a stream) rewritten as a complete MCAP with
    its summary and index (default: the name without `.part`). Every message of the finished chunks is kept;
    the partial file is left as it is. Returns (path, messages)."""
    import struct

    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    partial = Path(partial)
    target = Path(out) if out is not None else partial.with_name(partial.name.removesuffix(".part"))
    if target.exists():
        raise ValueError(f"{target} exists; name another output")
    with open(partial, "rb") as fh, AtomicFile(target) as dst:
        writer = Writer(dst, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library="dmarl (finished from a partial recording)")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        count = 0
        try:
            for schema, channel, message in NonSeekingReader(fh).iter_messages(log_time_order=False):
                if schema is not None and schema.id not in schemas:
                    schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
                if channel.id not in channels:
                    channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                                   schemas.get(channel.schema_id, 0),
                                                                   dict(channel.metadata))
                writer.add_message(channels[channel.id], log_time=message.log_time, data=message.data,
                                   publish_time=message.publish_time, sequence=message.sequence)
                count += 1
        except (McapError, struct.error, EOFError):
            pass  # the cut: the rest of the last chunk and the summary are missing
        writer.finish()
    return target, count
