"""ROS 2 (Jazzy) message types as Cyclone DDS IDL structs: ROS 2 DDS type names, XCDR1 (plain final structs).

Each class carries ``ROS_TYPE`` (e.g. ``nav_msgs/msg/OccupancyGrid``); its REP-2016 type hash is computed from
the class's own fields by `dmarl_msgs_py.typehash`. OccupancyGrid keeps its cells in a numpy int8 array and
encodes/decodes them with one buffer copy (`dmarl_msgs_py.codec`), producing the standard codec's bytes.
"""

# no `from __future__ import annotations`: cyclonedds resolves field annotations at run time

from dataclasses import dataclass, field

import cyclonedds.idl.types as t
import numpy as np
from cyclonedds.idl import IdlStruct

from .codec import decode_occupancy_grid, encode_occupancy_grid


def _dds_name(ros_type: str) -> str:
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


@dataclass
class Time(IdlStruct, typename=_dds_name("builtin_interfaces/msg/Time")):
    ROS_TYPE = "builtin_interfaces/msg/Time"
    sec: t.int32 = 0
    nanosec: t.uint32 = 0


@dataclass
class Header(IdlStruct, typename=_dds_name("std_msgs/msg/Header")):
    ROS_TYPE = "std_msgs/msg/Header"
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class Point(IdlStruct, typename=_dds_name("geometry_msgs/msg/Point")):
    ROS_TYPE = "geometry_msgs/msg/Point"
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename=_dds_name("geometry_msgs/msg/Quaternion")):
    ROS_TYPE = "geometry_msgs/msg/Quaternion"
    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0
    w: t.float64 = 1.0


@dataclass
class Pose(IdlStruct, typename=_dds_name("geometry_msgs/msg/Pose")):
    ROS_TYPE = "geometry_msgs/msg/Pose"
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseStamped(IdlStruct, typename=_dds_name("geometry_msgs/msg/PoseStamped")):
    ROS_TYPE = "geometry_msgs/msg/PoseStamped"
    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


@dataclass
class MapMetaData(IdlStruct, typename=_dds_name("nav_msgs/msg/MapMetaData")):
    ROS_TYPE = "nav_msgs/msg/MapMetaData"
    map_load_time: Time = field(default_factory=Time)
    resolution: t.float32 = 0.0
    width: t.uint32 = 0
    height: t.uint32 = 0
    origin: Pose = field(default_factory=Pose)


@dataclass
class OccupancyGrid(IdlStruct, typename=_dds_name("nav_msgs/msg/OccupancyGrid")):
    """`data` may be a numpy int8 array (fast path) or a list of ints."""

    ROS_TYPE = "nav_msgs/msg/OccupancyGrid"
    header: Header = field(default_factory=Header)
    info: MapMetaData = field(default_factory=MapMetaData)
    data: t.sequence[t.int8] = field(default_factory=lambda: np.zeros(0, dtype=np.int8))

    def serialize(self, buffer=None, endianness=None, use_version_2=None) -> bytes:
        if use_version_2 or endianness is not None or buffer is not None:
            return standard_serialize(self, use_version_2=use_version_2, endianness=endianness)
        return encode_occupancy_grid(self)

    @classmethod
    def deserialize(cls, data: bytes, has_header: bool = True, use_version_2=None):
        if not has_header or use_version_2:
            return cls.__idl__.deserialize(data, has_header=has_header, use_version_2=use_version_2)
        sec, nsec, frame_id, lsec, lnsec, res, width, height, (px, py, pz, qx, qy, qz, qw), cells = (
            decode_occupancy_grid(data)
        )
        origin = Pose(Point(px, py, pz), Quaternion(qx, qy, qz, qw))
        return cls(Header(Time(sec, nsec), frame_id), MapMetaData(Time(lsec, lnsec), res, width, height, origin), cells)


@dataclass
class String(IdlStruct, typename=_dds_name("std_msgs/msg/String")):
    ROS_TYPE = "std_msgs/msg/String"
    data: str = ""


@dataclass
class UInt8(IdlStruct, typename=_dds_name("std_msgs/msg/UInt8")):
    ROS_TYPE = "std_msgs/msg/UInt8"
    data: t.uint8 = 0


@dataclass
class AgentAction(IdlStruct, typename=_dds_name("dmarl_interfaces/msg/AgentAction")):
    """The project's message (interfaces/dmarl_interfaces/msg/AgentAction.msg): agent `agent_id` chose
    `action` (Eq. 6 order, 0..9) for simulator step `step`."""

    ROS_TYPE = "dmarl_interfaces/msg/AgentAction"
    header: Header = field(default_factory=Header)
    step: t.uint32 = 0
    agent_id: t.uint8 = 0
    action: t.uint8 = 0


AGENT_ACTION_MSG = """\
# The action agent <agent_id> chose for simulator step <step> (Eq. 6 order:
# 0 up, 1 up-right, 2 right, 3 down-right, 4 down, 5 down-left, 6 left, 7 up-left, 8 stay, 9 comm).
std_msgs/Header header
uint32 step
uint8 agent_id
uint8 action
"""  # the same text as interfaces/dmarl_interfaces/msg/AgentAction.msg (a test checks)


# ros_discovery_info (rmw_dds_common), so that `ros2 node list` shows our nodes
@dataclass
class Gid(IdlStruct, typename=_dds_name("rmw_dds_common/msg/Gid")):
    ROS_TYPE = "rmw_dds_common/msg/Gid"
    ROS_SCALARS = {"data": "char"}  # char[16] in the .msg; an octet on the wire
    data: t.array[t.uint8, 16] = field(default_factory=lambda: [0] * 16)


@dataclass
class NodeEntitiesInfo(IdlStruct, typename=_dds_name("rmw_dds_common/msg/NodeEntitiesInfo")):
    ROS_TYPE = "rmw_dds_common/msg/NodeEntitiesInfo"
    node_namespace: t.bounded_str[256] = "/"
    node_name: t.bounded_str[256] = ""
    reader_gid_seq: t.sequence[Gid] = field(default_factory=list)
    writer_gid_seq: t.sequence[Gid] = field(default_factory=list)


@dataclass
class ParticipantEntitiesInfo(IdlStruct, typename=_dds_name("rmw_dds_common/msg/ParticipantEntitiesInfo")):
    ROS_TYPE = "rmw_dds_common/msg/ParticipantEntitiesInfo"
    gid: Gid = field(default_factory=Gid)
    node_entities_info_seq: t.sequence[NodeEntitiesInfo] = field(default_factory=list)


def standard_serialize(msg: IdlStruct, **kwargs) -> bytes:
    """The cyclonedds-python codec, element by element (the reference for our fast path)."""
    if isinstance(msg, OccupancyGrid) and isinstance(msg.data, np.ndarray):
        msg = OccupancyGrid(msg.header, msg.info, msg.data.tolist())
    return type(msg).__idl__.serialize(msg, **kwargs)


def standard_deserialize(cls: type[IdlStruct], data: bytes) -> IdlStruct:
    return cls.__idl__.deserialize(data)


ALL_TYPES = (Time, Header, Point, Quaternion, Pose, PoseStamped, MapMetaData, OccupancyGrid, String, UInt8,
             AgentAction, Gid, NodeEntitiesInfo, ParticipantEntitiesInfo)
