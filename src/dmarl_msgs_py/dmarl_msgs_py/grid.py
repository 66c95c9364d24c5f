"""The grid contract at the message boundary: internal int8 (H, W) [y, x], 0 free / 1 occupied / 2 unexplored
<-> OccupancyGrid 0 / 100 / -1, row-major from cell (0, 0) at the bottom-left, origin its corner."""

import math

import numpy as np

from .msg import Header, MapMetaData, OccupancyGrid, Point, Pose, Quaternion, Time

FRAME_ID = "map"
WIRE_FREE, WIRE_OCCUPIED, WIRE_UNKNOWN = 0, 100, -1
_TO_WIRE = np.array([WIRE_FREE, WIRE_OCCUPIED, WIRE_UNKNOWN], dtype=np.int8)


class GridError(ValueError):
    """An OccupancyGrid or grid that breaks the contract; the message names the problem."""


def stamp_of(step: int, step_period: float = 0.1) -> Time:
    """Header stamp that carries a simulator step: step * step_period seconds."""
    total_ns = int(round(step * step_period * 1e9))
    return Time(sec=total_ns // 1_000_000_000, nanosec=total_ns % 1_000_000_000)


def step_of(stamp: Time, step_period: float = 0.1) -> int:
    return int(round((stamp.sec * 1e9 + stamp.nanosec) / (step_period * 1e9)))


def grid_to_msg(
    grid: np.ndarray,
    resolution: float = 0.5,
    stamp: Time | None = None,
    frame_id: str = FRAME_ID,
    origin_xy: tuple[float, float] = (0.0, 0.0),
) -> OccupancyGrid:
    """Internal 0/1/2 grid -> OccupancyGrid (0/100/-1)."""
    grid = np.asarray(grid)
    if grid.ndim != 2:
        raise GridError(f"grid must be 2-D (height, width), got shape {grid.shape}")
    if not (isinstance(resolution, (int, float)) and math.isfinite(resolution) and resolution > 0):
        raise GridError(f"resolution must be positive, got {resolution!r}")
    if grid.size and (grid.min() < 0 or grid.max() > 2):
        bad = grid[(grid < 0) | (grid > 2)].ravel()[0]
        raise GridError(f"internal grid values must be 0, 1 or 2, found {int(bad)}")
    stamp = stamp or Time()
    height, width = grid.shape
    info = MapMetaData(
        map_load_time=Time(stamp.sec, stamp.nanosec),
        resolution=float(resolution),
        width=width,
        height=height,
        origin=Pose(Point(float(origin_xy[0]), float(origin_xy[1]), 0.0), Quaternion(0.0, 0.0, 0.0, 1.0)),
    )
    return OccupancyGrid(Header(stamp, frame_id), info, _TO_WIRE[grid.astype(np.intp).ravel()])


def grid_from_msg(msg: OccupancyGrid, expected_shape: tuple[int, int] | None = None) -> np.ndarray:
    """OccupancyGrid -> internal (height, width) int8 0/1/2. Wire values 1..99 (probabilities) are read as
    occupied from 50 up, free below (the map_server convention). Raises GridError naming the problem."""
    width, height = int(msg.info.width), int(msg.info.height)
    data = msg.data if isinstance(msg.data, np.ndarray) else np.asarray(msg.data, dtype=np.int16)
    if width * height != data.size:
        raise GridError(
            f"size mismatch: width x height = {width} x {height} = {width * height} but data holds {data.size} cells"
        )
    if expected_shape is not None and (height, width) != tuple(expected_shape):
        want_h, want_w = expected_shape
        raise GridError(f"wrong size: map is {height} x {width} (height x width), expected {want_h} x {want_w}")
    res = float(msg.info.resolution)
    if not math.isfinite(res) or res <= 0:
        raise GridError(f"bad resolution: resolution must be positive, got {res}")
    values = data.astype(np.int16, copy=False)
    if values.size and (values.min() < -1 or values.max() > 100):
        bad = values[(values < -1) | (values > 100)].ravel()[0]
        raise GridError(f"illegal value: cell value {int(bad)} outside -1..100")
    out = np.where(values < 0, 2, np.where(values >= 50, 1, 0)).astype(np.int8)
    return out.reshape(height, width)


def cell_to_pose(y: int, x: int, resolution: float, stamp: Time | None = None, frame_id: str = FRAME_ID):
    """PoseStamped at the centre of cell [y, x] (x = (col + 0.5) l, y = (row + 0.5) l)."""
    from .msg import PoseStamped

    return PoseStamped(Header(stamp or Time(), frame_id),
                       Pose(Point((x + 0.5) * resolution, (y + 0.5) * resolution, 0.0), Quaternion()))


def pose_to_cell(msg, resolution: float) -> tuple[int, int]:
    """[y, x] cell of a PoseStamped."""
    return int(math.floor(msg.pose.position.y / resolution)), int(math.floor(msg.pose.position.x / resolution))
