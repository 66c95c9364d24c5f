"""The grid contract at the message boundary (nav_msgs/OccupancyGrid from the ROS 2 wheels): internal int8
(H, W) [y, x], 0 free / 1 occupied / 2 unexplored <-> wire 0 / 100 / -1, row-major from cell (0, 0) at the
bottom-left, origin its corner. A transmission map travels as an occupancy grid of agents (`transmission_to_msg`).
Simulation time: step t is stamped t * STEP_PERIOD seconds (also on /clock).

The cells travel as `array('b', bytes)`: assigning a numpy array to `OccupancyGrid.data` goes element by element
(414 µs for 50 x 50) where the byte copy takes about 2 µs; the reverse is a zero-copy `np.frombuffer`.
"""

from __future__ import annotations

import functools
import math
from array import array

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid

FRAME_ID = "map"
STEP_PERIOD = 0.1  # seconds of simulation time per step
ROUND_PERIOD_NS = 1_000_000  # relay round r of a step's map exchange is stamped r ms after the step's start
WIRE_FREE, WIRE_OCCUPIED, WIRE_UNKNOWN = 0, 100, -1
_TO_WIRE = np.array([WIRE_FREE, WIRE_OCCUPIED, WIRE_UNKNOWN], dtype=np.int8)
_STEP_NS = int(round(STEP_PERIOD * 1e9))
_ILLEGAL = 3
_FROM_WIRE = np.full(256, _ILLEGAL, dtype=np.int8)  # indexed by the wire byte read as uint8
_FROM_WIRE[0:50], _FROM_WIRE[50:101], _FROM_WIRE[255] = 0, 1, 2  # free below 50, occupied from 50, -1 unknown


class GridError(ValueError):
    """An OccupancyGrid or grid that breaks the contract; the message names the problem."""


def stamp_of(step: int, round_: int = 0) -> Time:
    """The stamp of step `step` (and relay round `round_` within it): simulation time."""
    total_ns = int(step) * _STEP_NS + int(round_) * ROUND_PERIOD_NS
    return Time(sec=total_ns // 1_000_000_000, nanosec=total_ns % 1_000_000_000)


def step_and_round(stamp: Time) -> tuple[int, int]:
    """(step, relay round) of a stamp made by `stamp_of`."""
    return step_and_round_ns(int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec))


def step_of(stamp: Time) -> int:
    return step_and_round(stamp)[0]


def grid_to_msg(grid: np.ndarray, resolution: float = 0.5, stamp: Time | None = None, frame_id: str = FRAME_ID,
                origin_xy: tuple[float, float] = (0.0, 0.0)) -> OccupancyGrid:
    """Internal 0/1/2 grid -> OccupancyGrid (0/100/-1)."""
    grid = _checked_grid(grid, 2, "grid")
    return _occupancy_msg(_TO_WIRE[grid.astype(np.intp).ravel()], grid.shape, resolution, stamp, frame_id, origin_xy)


def transmission_to_msg(trans: np.ndarray, radio_range: np.ndarray, resolution: float = 0.5,
                        stamp: Time | None = None, frame_id: str = FRAME_ID,
                        origin_xy: tuple[float, float] = (0.0, 0.0)) -> OccupancyGrid:
    """A transmission map as what it is, an occupancy grid of agents: 100 at the cell of every agent within r_c
    (the receiver included), 0 at the other cells within r_c (no agent there), -1 beyond r_c (the receiver cannot
    know). `trans` is internal 0 / 1 (AGENT_IN_RANGE), `radio_range` the (H, W) bool disk of cells within r_c."""
    trans = _checked_grid(trans, 1, "transmission map")
    radio_range = np.asarray(radio_range, dtype=bool)
    if radio_range.shape != trans.shape:
        raise GridError(f"radio range shape {radio_range.shape} differs from the transmission map's {trans.shape}")
    if (trans.astype(bool) & ~radio_range).any():
        raise GridError("transmission map marks an agent outside the radio range")
    wire = np.where(trans.astype(bool), WIRE_OCCUPIED, np.where(radio_range, WIRE_FREE, WIRE_UNKNOWN))
    return _occupancy_msg(wire.astype(np.int8).ravel(), trans.shape, resolution, stamp, frame_id, origin_xy)


def _checked_grid(grid: np.ndarray, top: int, what: str) -> np.ndarray:
    """`grid` as an array, refused unless 2-D with internal values 0..top."""
    grid = np.asarray(grid)
    if grid.ndim != 2:
        raise GridError(f"{what} must be 2-D (height, width), got shape {grid.shape}")
    if grid.size and (grid.min() < 0 or grid.max() > top):
        bad = grid[(grid < 0) | (grid > top)].ravel()[0]
        legal = ", ".join(str(v) for v in range(top)) + f" or {top}"
        raise GridError(f"internal {what} values must be {legal}, found {int(bad)}")
    return grid


def _occupancy_msg(wire: np.ndarray, shape: tuple[int, int], resolution: float, stamp: Time | None,
                   frame_id: str, origin_xy: tuple[float, float]) -> OccupancyGrid:
    """An OccupancyGrid around wire cells (int8, row-major): the header and metadata every map shares."""
    if not (isinstance(resolution, (int, float)) and math.isfinite(resolution) and resolution > 0):
        raise GridError(f"resolution must be positive, got {resolution!r}")
    stamp = stamp or Time()
    msg = OccupancyGrid()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.info.map_load_time = stamp
    msg.info.resolution = float(resolution)
    msg.info.height, msg.info.width = shape
    msg.info.origin.position.x, msg.info.origin.position.y = float(origin_xy[0]), float(origin_xy[1])
    msg.info.origin.orientation.w = 1.0
    msg.data = array("b", wire.tobytes())
    return msg


def grid_from_msg(msg: OccupancyGrid, expected_shape: tuple[int, int] | None = None,
                  expected_resolution: float | None = None) -> np.ndarray:
    """OccupancyGrid -> internal (height, width) int8 0/1/2. Wire values 1..99 (probabilities) are read as
    occupied from 50 up, free below (the map_server convention). Raises GridError naming the problem."""
    data = _wire_cells(msg, expected_shape, expected_resolution)
    out = _FROM_WIRE[data.view(np.uint8)]
    if (out == _ILLEGAL).any():
        bad = data[out == _ILLEGAL].ravel()[0]
        raise GridError(f"illegal value: cell value {int(bad)} outside -1..100")
    return out.reshape(int(msg.info.height), int(msg.info.width))


def transmission_from_msg(msg: OccupancyGrid, expected_shape: tuple[int, int] | None = None,
                          expected_resolution: float | None = None) -> np.ndarray:
    """An agent-occupancy OccupancyGrid (see `transmission_to_msg`) -> internal (height, width) int8: 1 at the
    cells of agents in range, 0 elsewhere. Only -1, 0 and 100 are legal: a transmission map is not a
    probability map. Raises GridError naming the problem."""
    data = _wire_cells(msg, expected_shape, expected_resolution)
    legal = (data == WIRE_FREE) | (data == WIRE_OCCUPIED) | (data == WIRE_UNKNOWN)
    if not legal.all():
        bad = data[~legal].ravel()[0]
        raise GridError(f"illegal value: transmission map cell value {int(bad)}; it holds -1, 0 or 100 only")
    return (data == WIRE_OCCUPIED).astype(np.int8).reshape(int(msg.info.height), int(msg.info.width))


def _wire_cells(msg: OccupancyGrid, expected_shape: tuple[int, int] | None,
                expected_resolution: float | None) -> np.ndarray:
    """The cells of an OccupancyGrid as a flat int8 array, after checking size, shape and resolution."""
    width, height = int(msg.info.width), int(msg.info.height)
    data = np.frombuffer(msg.data, dtype=np.int8) if isinstance(msg.data, array) else np.asarray(msg.data, np.int16)
    if width * height != data.size:
        raise GridError(
            f"size mismatch: width x height = {width} x {height} = {width * height} but data holds {data.size} cells"
        )
    if width == 0 or height == 0:
        raise GridError(f"empty map: {height} x {width} cells")
    if expected_shape is not None and (height, width) != tuple(expected_shape):
        want_h, want_w = expected_shape
        raise GridError(f"wrong size: map is {height} x {width} (height x width), expected {want_h} x {want_w}")
    res = float(msg.info.resolution)
    if not math.isfinite(res) or res <= 0:
        raise GridError(f"bad resolution: resolution must be positive, got {res}")
    if expected_resolution is not None and abs(res - expected_resolution) > 1e-6 * expected_resolution:
        raise GridError(f"wrong resolution: {res} m per cell, expected {expected_resolution}")
    if data.dtype != np.int8:  # a plain list: check the range before the byte view
        if data.min() < -128 or data.max() > 127:
            bad = data[(data < -1) | (data > 100)].ravel()[0]
            raise GridError(f"illegal value: cell value {int(bad)} outside -1..100")
        data = data.astype(np.int8)
    return data


def cell_to_pose(y: int, x: int, resolution: float, stamp: Time | None = None, frame_id: str = FRAME_ID,
                 origin_xy: tuple[float, float] = (0.0, 0.0)) -> PoseStamped:
    """PoseStamped at the centre of cell [y, x] (x = origin + (col + 0.5) l, y = origin + (row + 0.5) l)."""
    msg = PoseStamped()
    msg.header.stamp = stamp or Time()
    msg.header.frame_id = frame_id
    msg.pose.position.x = origin_xy[0] + (x + 0.5) * resolution
    msg.pose.position.y = origin_xy[1] + (y + 0.5) * resolution
    msg.pose.orientation.w = 1.0
    return msg


def pose_to_cell(msg: PoseStamped, resolution: float, origin_xy: tuple[float, float] = (0.0, 0.0)) -> tuple[int, int]:
    """[y, x] cell of a PoseStamped."""
    return (int(math.floor((msg.pose.position.y - origin_xy[1]) / resolution)),
            int(math.floor((msg.pose.position.x - origin_xy[0]) / resolution)))


# ---------------------------------------------------------------------------------------------- serialized form
# A subscription that takes the serialized bytes (rclpy's raw=True) can refuse a message by its length and stamp
# before converting anything: a flood of wrong-sized or out-of-window maps then costs a length compare each.

_CDR_HEADERS = {b"\x00\x00": ">", b"\x00\x01": "<"}  # CDR big / little endian encapsulation


def wire_stamp_ns(data: bytes) -> int:
    """The header stamp (ns) of a serialized message that starts with std_msgs/Header (OccupancyGrid,
    PoseStamped), read from the bytes; GridError if they are not CDR."""
    import struct

    order = _CDR_HEADERS.get(bytes(data[:2]))
    if order is None or len(data) < 12:
        raise GridError("bad encoding: not a CDR message")
    sec, nanosec = struct.unpack_from(order + "iI", data, 4)
    return sec * 1_000_000_000 + nanosec


def step_and_round_ns(total_ns: int) -> tuple[int, int]:
    """(step, relay round) of a stamp in nanoseconds (see `step_and_round`)."""
    step, rest = divmod(total_ns, _STEP_NS)
    return int(step), int(round(rest / ROUND_PERIOD_NS))


def grid_wire_sizes(shape: tuple[int, int]) -> tuple[int, ...]:
    """The lengths a serialized OccupancyGrid of `shape` in frame `map` may have: what rclpy.serialization gives,
    and the same rounded up to a multiple of 4, as a publisher's CDR pads it on the wire (the encapsulation
    header counts the padding)."""
    return _with_padding(_wire_size(int(shape[0]), int(shape[1])))


def _with_padding(n: int) -> tuple[int, ...]:
    return tuple(sorted({n, n + (-n) % 4}))


@functools.cache
def pose_wire_sizes() -> tuple[int, ...]:
    """The lengths a serialized PoseStamped in frame `map` may have (see `grid_wire_sizes`)."""
    from rclpy.serialization import serialize_message

    return _with_padding(len(serialize_message(cell_to_pose(0, 0, 1.0))))


@functools.lru_cache(maxsize=16)
def _wire_size(height: int, width: int) -> int:
    from rclpy.serialization import serialize_message

    return len(serialize_message(grid_to_msg(np.zeros((height, width), np.int8))))


def from_wire(data: bytes, msg_type: type):
    """A serialized message -> `msg_type`; GridError('bad encoding: ...') for bytes that do not decode as one."""
    from rclpy.serialization import deserialize_message

    try:
        return deserialize_message(data, msg_type)
    except RuntimeError as exc:  # rclpy's RMWError: the CDR does not fit the type
        raise GridError(f"bad encoding: {str(exc).splitlines()[0][:120]}") from None
