"""Record topics as `ros2 bag record -s mcap -o BAG` does: a bag folder BAG/ with BAG_0.mcap and metadata.yaml
(rosbag2's version 9: topics, types, QoS, counts, start and duration; the same text in the MCAP's `rosbag2`
metadata record). The MCAP has `ros2msg` schemas, `cdr` channels whose metadata carries `offered_qos_profiles`
(so a replayed /map is latched again) and `topic_type_hash`, messages as the CDR bytes rclpy received (raw
subscriptions) or `rclpy.serialization` produced.

The MCAP is written under `<name>.part` and renamed when closed (dmarl_core.fileio.AtomicFile), so a reader
never sees half of it; a recording cut by a crash stays readable up to its last chunk under `.part`, and
`finish_partial` makes it a complete bag again."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import yaml
from mcap.writer import CompressionType, Writer
from rclpy.qos import QoSProfile

from dmarl_core.fileio import AtomicFile, atomic_write
from dmarl_msgs_py.qos import rosbag2_dict, rosbag2_yaml

BAG_VERSION = 9  # rosbag2's metadata version in Jazzy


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
                    f"keeps its finished chunks; `dmarl recording finish {self.partial}` makes it a complete bag")
        self._file.abort(keep_temp=True)

    def close(self, metadata: dict[str, dict[str, str]] | None = None) -> Path | None:
        """Finish the file (with these MCAP metadata records): the complete MCAP's path, or None if the recording
        was cut (see `cut`)."""
        if not self.cut:
            try:
                for name, record in (metadata or {}).items():
                    self._writer.add_metadata(name, record)
                self._writer.finish()
                return self._file.commit()
            except OSError as exc:
                self._cut(exc)
        return None


def bag_info(mcap_name: str, topics: dict[str, dict], first_ns: int, last_ns: int) -> dict:
    """rosbag2_bagfile_information (version 9) of a one-file MCAP bag; `topics`: name -> {type, qos (a list of
    offered profiles as dicts), hash, count}."""
    count = sum(t["count"] for t in topics.values())
    start, duration = (first_ns, last_ns - first_ns) if count else (0, 0)
    return {
        "version": BAG_VERSION, "storage_identifier": "mcap", "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start}, "message_count": count,
        "topics_with_message_count": [
            {"topic_metadata": {"name": name, "type": t["type"], "serialization_format": "cdr",
                                "offered_qos_profiles": t["qos"], "type_description_hash": t["hash"]},
             "message_count": t["count"]} for name, t in topics.items()],
        "compression_format": "", "compression_mode": "", "relative_file_paths": [mcap_name],
        "files": [{"path": mcap_name, "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": {"nanoseconds": duration}, "message_count": count}],
        "custom_data": None, "ros_distro": "jazzy",
    }


def write_bag_metadata(folder: Path, info: dict) -> Path:
    return atomic_write(folder / "metadata.yaml",
                        yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False).encode())


def bag_file(folder: str | os.PathLike) -> Path:
    """The MCAP of bag folder BAG, as rosbag2 names it: BAG/BAG_0.mcap."""
    folder = Path(folder)
    return folder / f"{folder.name}_0.mcap"


# free space a recording leaves on its disk (at most a tenth of the disk): the run's results are written there too
RECORD_RESERVE_BYTES = 64 << 20


class BagRecorder:
    """A rosbag2 bag folder: BAG/BAG_0.mcap (an McapRecorder) and, when closed, BAG/metadata.yaml.

    Bounded: a message larger than `max_message_bytes` (more than any node of the run sends) is not recorded but
    counted (`refused`), and once the bag's disk has less than `reserve_bytes` (at most a tenth of the disk) free
    the recording stops there, the bag is closed whole and the space is left to the run's results (`cut` says so)."""

    def __init__(self, folder: str | os.PathLike, max_message_bytes: int = 1 << 30,
                 reserve_bytes: int = RECORD_RESERVE_BYTES):
        self.folder = Path(folder)
        self.max_message_bytes, self.reserve_bytes = max_message_bytes, reserve_bytes
        self.refused: dict[str, int] = {}  # topic: messages over the size bound
        self.stopped = ""  # why the recording stopped before the end (the bag is still closed whole)
        if self.folder.suffix == ".mcap" or self.folder.is_file():
            raise ValueError(f"--record {self.folder}: name a bag folder (as `ros2 bag record -o` does), not a file")
        if self.folder.is_dir() and any(self.folder.iterdir()):
            raise ValueError(f"--record {self.folder}: the folder exists and is not empty; name a new bag")
        self.folder.mkdir(parents=True, exist_ok=True)
        self.reserve_bytes = min(reserve_bytes, shutil.disk_usage(self.folder).total // 10)
        self.mcap = McapRecorder(bag_file(self.folder))
        self.topics: dict[str, dict] = {}
        self.first_ns, self.last_ns = 0, 0

    @property
    def cut(self) -> str:
        return self.mcap.cut or self.stopped

    @property
    def count(self) -> int:
        return self.mcap.count

    def add_channel(self, topic: str, ros_type: str, qos: QoSProfile, type_hash: str) -> int:
        self.topics.setdefault(topic, {"type": ros_type, "qos": [rosbag2_dict(qos)], "hash": type_hash, "count": 0})
        return self.mcap.add_channel(topic, ros_type, qos, type_hash)

    def write(self, topic: str, data: bytes, log_time_ns: int) -> bool:
        if self.stopped:
            return False
        if len(data) > self.max_message_bytes:
            self.refused[topic] = self.refused.get(topic, 0) + 1
            return False
        if self.mcap.count % 64 == 0 and shutil.disk_usage(self.folder).free < self.reserve_bytes:
            self.stopped = (f"the recording stopped after {self.mcap.count} messages: less than "
                            f"{self.reserve_bytes >> 20} MiB free on {self.folder}'s disk, kept for the run's "
                            "results; the bag is complete up to there")
            return False
        if not self.mcap.write(topic, data, log_time_ns):
            return False
        self.topics[topic]["count"] += 1
        self.first_ns = self.first_ns or log_time_ns
        self.last_ns = max(self.last_ns, log_time_ns)
        return True

    def close(self) -> Path | None:
        """The bag folder, complete; None if the recording was cut (the `.part` keeps its finished chunks)."""
        info = bag_info(bag_file(self.folder).name, self.topics, self.first_ns, self.last_ns)
        text = yaml.safe_dump(info, sort_keys=False)
        if self.mcap.close({"rosbag2": {"serialized_metadata": text, "ROS_DISTRO": "jazzy"}}) is None:
            return None
        try:
            write_bag_metadata(self.folder, info)
        except OSError as exc:
            self.mcap.cut = (f"{self.folder / 'metadata.yaml'} could not be written ({exc.strerror or exc}); "
                             f"{bag_file(self.folder)} is complete, `dmarl recording finish` is not needed")
            return None
        return self.folder


def finish_partial(partial: str | os.PathLike, out: str | os.PathLike | None = None) -> tuple[Path, int]:
    """A recording cut by a crash (`BAG/BAG_0.mcap.part`, readable only as a stream) rewritten as a complete MCAP
    with its summary, index and `rosbag2` record (default: the name without `.part`), and, inside a bag folder,
    its metadata.yaml: a complete bag again. Every message of the finished chunks is kept; the partial file is
    left as it is. Returns (path, messages)."""
    import struct

    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    partial = Path(partial)
    target = Path(out) if out is not None else partial.with_name(partial.name.removesuffix(".part"))
    if target.exists():
        raise ValueError(f"{target} exists; name another output")
    topics: dict[str, dict] = {}
    first, last = 0, 0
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
                    topics[channel.topic] = {
                        "type": schema.name if schema is not None else "",
                        "qos": yaml.safe_load(channel.metadata.get("offered_qos_profiles", "")) or [],
                        "hash": channel.metadata.get("topic_type_hash", ""), "count": 0}
                writer.add_message(channels[channel.id], log_time=message.log_time, data=message.data,
                                   publish_time=message.publish_time, sequence=message.sequence)
                topics[channel.topic]["count"] += 1
                first = min(first or message.log_time, message.log_time)
                last = max(last, message.log_time)
                count += 1
        except (McapError, struct.error, EOFError):
            pass  # the cut: the rest of the last chunk and the summary are missing
        info = bag_info(target.name, topics, first, last)
        writer.add_metadata("rosbag2", {"serialized_metadata": yaml.safe_dump(info, sort_keys=False),
                                        "ROS_DISTRO": "jazzy"})
        writer.finish()
    if target == bag_file(target.parent) and not (target.parent / "metadata.yaml").exists():
        write_bag_metadata(target.parent, info)
    return target, count
