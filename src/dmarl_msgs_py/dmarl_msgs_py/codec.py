"""OccupancyGrid <-> XCDR1 bytes with numpy: one copy for the cells instead of one Python call per cell.

Layout (little-endian, alignment counted from the end of the 4-byte encapsulation header):
Header {Time {int32 sec, uint32 nanosec}, string frame_id}, MapMetaData {Time, float32 resolution,
uint32 width, uint32 height, Pose {Point {3 x float64}, Quaternion {4 x float64}}}, sequence<int8> data.
"""

from __future__ import annotations

import struct

import numpy as np

ENCAPSULATION_CDR_LE = b"\x00\x01\x00\x00"
_TIME = struct.Struct("<iI")
_META = struct.Struct("<iIfII")  # map_load_time, resolution, width, height
_POSE = struct.Struct("<7d")


class DecodeError(ValueError):
    """Bytes that are not a well-formed OccupancyGrid; the message says where."""


def _pad(offset: int, align: int) -> int:
    return (-offset) % align


def encode_occupancy_grid(msg) -> bytes:
    data = msg.data
    cells = data if isinstance(data, np.ndarray) else np.asarray(data, dtype=np.int8)
    if cells.dtype != np.int8:
        cells = cells.astype(np.int8)
    frame = msg.header.frame_id.encode("utf-8") + b"\x00"
    out = bytearray()
    out += _TIME.pack(msg.header.stamp.sec, msg.header.stamp.nanosec)
    out += struct.pack("<I", len(frame)) + frame
    out += b"\x00" * _pad(len(out), 4)
    info = msg.info
    out += _META.pack(info.map_load_time.sec, info.map_load_time.nanosec, info.resolution, info.width, info.height)
    out += b"\x00" * _pad(len(out), 8)
    p, q = info.origin.position, info.origin.orientation
    out += _POSE.pack(p.x, p.y, p.z, q.x, q.y, q.z, q.w)
    out += struct.pack("<I", cells.size)
    return ENCAPSULATION_CDR_LE + bytes(out) + np.ascontiguousarray(cells).tobytes()


def decode_occupancy_grid(raw: bytes) -> tuple:
    """(sec, nanosec, frame_id, load_sec, load_nanosec, resolution, width, height, pose[7], cells)."""
    if len(raw) < 4 or raw[:2] != b"\x00\x01":
        raise DecodeError(f"not little-endian plain CDR (encapsulation {raw[:4].hex() or 'missing'})")
    body = memoryview(raw)[4:]
    try:
        sec, nanosec = _TIME.unpack_from(body, 0)
        (n,) = struct.unpack_from("<I", body, 8)
        if n < 1 or 12 + n > len(body):
            raise DecodeError(f"frame_id length {n} does not fit in {len(body)} bytes")
        frame_id = bytes(body[12 : 12 + n - 1]).decode("utf-8")
        off = 12 + n
        off += _pad(off, 4)
        t_sec, t_nsec, resolution, width, height = _META.unpack_from(body, off)
        off += _META.size
        off += _pad(off, 8)
        px, py, pz, qx, qy, qz, qw = _POSE.unpack_from(body, off)
        off += _POSE.size
        (count,) = struct.unpack_from("<I", body, off)
        off += 4
    except struct.error as exc:
        raise DecodeError(f"truncated OccupancyGrid ({len(raw)} bytes): {exc}") from None
    except UnicodeDecodeError:
        raise DecodeError("frame_id is not UTF-8") from None
    if off + count > len(body):
        raise DecodeError(f"data claims {count} cells but only {len(body) - off} bytes follow")
    cells = np.frombuffer(body, dtype=np.int8, count=count, offset=off).copy()
    return sec, nanosec, frame_id, t_sec, t_nsec, resolution, width, height, (px, py, pz, qx, qy, qz, qw), cells
