"""Every message type against rosbags (an independent CDR codec with the ROS 2 Jazzy definitions)."""

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from dmarl_msgs_py import msg as M
from dmarl_msgs_py.codec import DecodeError
from dmarl_msgs_py.typehash import type_hash

ROOT = Path(__file__).resolve().parents[1]
STORE = get_typestore(Stores.ROS2_JAZZY)
STORE.register(get_types_from_msg((ROOT / "interfaces/dmarl_interfaces/msg/AgentAction.msg").read_text(),
                                  "dmarl_interfaces/msg/AgentAction"))

# from ../shared/ros2-wire.md (computed from the Jazzy type descriptions)
DOCUMENTED_HASHES = {
    "nav_msgs/msg/OccupancyGrid": "RIHS01_8d348150c12913a31ee0ec170fbf25089e4745d17035792a1ba94d6f0bc0cfc7",
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "nav_msgs/msg/MapMetaData": "RIHS01_2772d4b2000ef2b35dbaeb80fd3946c1369f817fb4f75677d916d27c17d763c8",
    "std_msgs/msg/Header": "RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01",
    "geometry_msgs/msg/PoseStamped": "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    "std_msgs/msg/UInt8": "RIHS01_6138bd83d8c3569cb80a667db03cfc1629f529fee79d944c39c34e352e72f010",
}


def header():
    return M.Header(M.Time(1765, 123456789), "map")


def pose():
    return M.Pose(M.Point(1.5, -2.25, 0.125), M.Quaternion(0.0, 0.0, 0.38268343, 0.92387953))


SAMPLES = {
    M.Time: M.Time(-5, 4_000_000_000),
    M.Header: header(),
    M.Point: M.Point(1.0, 2.0, -3.5),
    M.Quaternion: M.Quaternion(0.1, 0.2, 0.3, 0.9),
    M.Pose: pose(),
    M.PoseStamped: M.PoseStamped(header(), pose()),
    M.MapMetaData: M.MapMetaData(M.Time(3, 4), 0.5, 7, 3, pose()),
    M.OccupancyGrid: M.OccupancyGrid(header(), M.MapMetaData(M.Time(3, 4), 0.5, 7, 3, pose()),
                                     np.array([0, 100, -1, 50] * 5 + [7], dtype=np.int8)),
    M.String: M.String("héllo, robots"),
    M.UInt8: M.UInt8(254),
    M.AgentAction: M.AgentAction(header(), 4_000_000_001, 3, 9),
    M.Gid: M.Gid(list(range(16))),
    M.NodeEntitiesInfo: M.NodeEntitiesInfo("/agent_1", "agent", [M.Gid([7] * 16)], [M.Gid([1] * 16), M.Gid([2] * 16)]),
    M.ParticipantEntitiesInfo: M.ParticipantEntitiesInfo(M.Gid([9] * 16), [M.NodeEntitiesInfo("/", "sim", [], [])]),
}


def as_plain(value):
    """Nested values of either codec's objects as plain Python for comparison."""
    if isinstance(value, np.ndarray):
        return [int(v) for v in value.tolist()]
    if isinstance(value, bytes):
        return list(value)
    if isinstance(value, (list, tuple)):
        return [as_plain(v) for v in value]
    if hasattr(value, "__dataclass_fields__"):
        return {k: as_plain(getattr(value, k)) for k in value.__dataclass_fields__ if not k.startswith("__")}
    if isinstance(value, float):
        return round(value, 6)
    return value


@pytest.mark.parametrize("cls", M.ALL_TYPES, ids=lambda c: c.ROS_TYPE)
def test_round_trip_with_rosbags(cls):
    sample = SAMPLES[cls]
    ours = sample.serialize()
    assert ours[:4] == b"\x00\x01\x00\x00"  # XCDR1 little-endian
    theirs_obj = STORE.deserialize_cdr(ours, cls.ROS_TYPE)
    assert as_plain(theirs_obj) == as_plain(sample)
    theirs = bytes(STORE.serialize_cdr(theirs_obj, cls.ROS_TYPE))
    assert theirs == ours.ljust(len(theirs), b"\x00")
    back = cls.deserialize(theirs)
    assert as_plain(back) == as_plain(sample)


@pytest.mark.parametrize("cls", M.ALL_TYPES, ids=lambda c: c.ROS_TYPE)
def test_type_names_and_hashes(cls):
    pkg, kind, name = cls.ROS_TYPE.split("/")
    assert cls.__idl_typename__ == f"{pkg}::{kind}::dds_::{name}_"
    assert type_hash(cls) == STORE.hash_rihs01(cls.ROS_TYPE)
    if cls.ROS_TYPE in DOCUMENTED_HASHES:
        assert type_hash(cls) == DOCUMENTED_HASHES[cls.ROS_TYPE]


@settings(max_examples=60, deadline=None)
@given(
    width=st.integers(0, 40), height=st.integers(0, 40), frame=st.text(max_size=12),
    res=st.floats(0.0625, 10, width=32), sec=st.integers(-2**31, 2**31 - 1), seed=st.integers(0, 2**16),
)
def test_fast_codec_equals_standard_codec(width, height, frame, res, sec, seed):
    cells = np.random.default_rng(seed).integers(-128, 128, size=width * height).astype(np.int8)
    grid = M.OccupancyGrid(M.Header(M.Time(sec, 5), frame), M.MapMetaData(M.Time(1, 2), res, width, height, pose()),
                           cells)
    fast = grid.serialize()
    assert fast == M.standard_serialize(grid)
    back = M.OccupancyGrid.deserialize(fast)
    np.testing.assert_array_equal(back.data, cells)
    assert back.header.frame_id == frame and back.info.width == width and math.isclose(back.info.resolution, res)
    std = M.standard_deserialize(M.OccupancyGrid, fast)
    assert list(std.data) == cells.tolist()


def test_truncated_and_foreign_bytes_are_decode_errors():
    raw = SAMPLES[M.OccupancyGrid].serialize()
    for cut in (0, 3, 10, 40, len(raw) - 1):
        with pytest.raises(DecodeError):
            M.OccupancyGrid.deserialize(raw[:cut])
    with pytest.raises(DecodeError, match="encapsulation"):
        M.OccupancyGrid.deserialize(b"\x00\x03\x00\x00" + raw[4:])  # XCDR2
