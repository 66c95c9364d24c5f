"""Ground-truth maps: seeded generation with connected free space, start positions, map_server files.

A map is an int8 array of shape (H, W) indexed [y, x], row 0 at the bottom, 0 free and 1 occupied.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from scipy import ndimage

from dmarl_core.fileio import atomic_write

from .cells import FREE, OCCUPIED, UNKNOWN
from .config import MAP_FAMILIES, MAX_MAP_CELLS, START_PLACEMENTS

EIGHT_CONNECTED = np.ones((3, 3), dtype=bool)


class MapFileError(ValueError):
    """A map file is malformed, inconsistent or has disconnected free space; the message names the file."""


# ---------------------------------------------------------------- generation


def generate_map(
    rng: np.random.Generator, size: int, density: float = 0.2, family: str = "rect"
) -> np.ndarray:
    """A (size, size) map with about `density` occupied cells and one 8-connected free region.
    ('rooms' walls alone occupy about 11 %, so that family never goes below it.)"""
    if family not in MAP_FAMILIES:
        raise ValueError(f"unknown map family {family!r}; known: {MAP_FAMILIES}")
    build = _rect_obstacles if family == "rect" else _rooms
    for _ in range(50):  # redraw when filling cut-off pockets overshoots the density
        grid = keep_largest_free_region(build(rng, size, density))
        if grid.mean() <= max(density, 0.11) + 0.05:
            break
    return grid


def _add_rectangles(rng: np.random.Generator, grid: np.ndarray, density: float, sides: tuple[int, int]) -> None:
    """Random axis-aligned rectangles (sides in [lo, hi]) until `density` of the cells are occupied."""
    size = grid.shape[0]
    while grid.sum() < density * size * size:
        h, w = rng.integers(sides[0], sides[1] + 1, size=2)
        y, x = rng.integers(0, size - h + 1), rng.integers(0, size - w + 1)
        grid[y : y + h, x : x + w] = OCCUPIED


def _rect_obstacles(rng: np.random.Generator, size: int, density: float) -> np.ndarray:
    grid = np.zeros((size, size), dtype=np.int8)
    _add_rectangles(rng, grid, density, (2, max(3, size // 7)))
    return grid


def _rooms(rng: np.random.Generator, size: int, density: float) -> np.ndarray:
    """Walls on a jittered lattice with doorways, then rectangles up to the density."""
    grid = np.zeros((size, size), dtype=np.int8)
    room = max(6, size // 5)
    for axis in (0, 1):
        for c in range(room, size - 2, room):
            c = int(np.clip(c + rng.integers(-1, 2), 1, size - 2))
            line = np.ones(size, dtype=bool)
            for start in range(0, size, room):  # one door of width 3 per room side
                end = min(size, start + room)
                if end - start >= 4:
                    d = int(rng.integers(start, end - 2))
                    line[d : d + 3] = False
                else:
                    line[start:end] = False
            if axis == 0:
                grid[c, line] = OCCUPIED
            else:
                grid[line, c] = OCCUPIED
    _add_rectangles(rng, grid, density, (1, max(2, size // 12)))
    return grid


def free_regions(grid: np.ndarray) -> tuple[np.ndarray, int]:
    """8-connected labels of free cells (moves are 8-directional) and their count."""
    labels, count = ndimage.label(grid == FREE, structure=EIGHT_CONNECTED)
    return labels, int(count)


def keep_largest_free_region(grid: np.ndarray) -> np.ndarray:
    """Fill every free region but the largest, so all free cells are reachable."""
    labels, count = free_regions(grid)
    if count <= 1:
        return grid.astype(np.int8, copy=True)
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    keep = int(np.argmax(sizes))
    out = grid.astype(np.int8, copy=True)
    out[(labels != keep) & (grid == FREE)] = OCCUPIED
    return out


def check_map(grid: np.ndarray, source: str = "map") -> np.ndarray:
    """Validate a ground-truth map; returns it as int8. Raises MapFileError naming `source`."""
    grid = np.asarray(grid)
    if grid.ndim != 2 or min(grid.shape) < 1:
        raise MapFileError(f"{source}: a map must be a 2-D array, got shape {grid.shape}")
    if not np.isin(grid, (FREE, OCCUPIED)).all():
        bad = np.unique(grid[~np.isin(grid, (FREE, OCCUPIED))])[:5]
        raise MapFileError(f"{source}: ground-truth cells must be 0 (free) or 1 (occupied), found {bad.tolist()}")
    _, count = free_regions(grid)
    if count == 0:
        raise MapFileError(f"{source}: the map has no free cell")
    if count > 1:
        labels, _ = free_regions(grid)
        sizes = sorted(np.bincount(labels.ravel())[1:].tolist(), reverse=True)
        raise MapFileError(
            f"{source}: free space is not connected: {count} separate regions of sizes {sizes[:6]}; "
            "every free cell must be reachable"
        )
    return grid.astype(np.int8, copy=False)


def sample_starts(
    rng: np.random.Generator, grid: np.ndarray, num_agents: int, placement: str, comm_cells: float
) -> np.ndarray:
    """Distinct free start cells, shape (num_agents, 2) as [y, x]."""
    if placement not in START_PLACEMENTS:
        raise ValueError(f"unknown start placement {placement!r}; known: {START_PLACEMENTS}")
    free = np.argwhere(grid == FREE)
    if num_agents > len(free):
        raise ValueError(f"num_agents={num_agents} exceeds the {len(free)} free cells of the map")
    if placement == "uniform":
        chosen = free[rng.choice(len(free), size=num_agents, replace=False)]
    else:
        centre = free[rng.integers(len(free))]
        radius = comm_cells / 2.0
        while True:
            near = free[np.hypot(*(free - centre).T) <= radius]
            if len(near) >= num_agents:
                break
            radius += 1.0
        chosen = near[rng.choice(len(near), size=num_agents, replace=False)]
    return chosen.astype(np.int64)


def check_starts(grid: np.ndarray, starts: np.ndarray, num_agents: int) -> np.ndarray:
    starts = np.asarray(starts, dtype=np.int64)
    if starts.shape != (num_agents, 2):
        raise ValueError(f"starts must have shape ({num_agents}, 2) as [y, x], got {starts.shape}")
    h, w = grid.shape
    for k, (y, x) in enumerate(starts):
        if not (0 <= y < h and 0 <= x < w):
            raise ValueError(f"start of agent {k} at [y={y}, x={x}] is outside the {h}x{w} map")
        if grid[y, x] != FREE:
            raise ValueError(f"start of agent {k} at [y={y}, x={x}] is not a free cell")
    if len({(int(y), int(x)) for y, x in starts}) != num_agents:
        raise ValueError("start cells must be distinct")
    return starts


# ---------------------------------------------------------------- map_server files


@dataclass(frozen=True)
class MapFile:
    grid: np.ndarray  # (H, W) int8, 0 free / 1 occupied: the world, at `resolution`
    resolution: float
    origin: tuple[float, float, float]
    notes: tuple[str, ...] = ()  # what loading did to the file's map, in words (shown to the user)


MAP_MODES = ("trinary", "scale", "raw")


def write_map_yaml(
    path: str | os.PathLike,
    grid: np.ndarray,
    resolution: float,
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0),
    extra: dict | None = None,
) -> Path:
    """Write a ROS map_server map (YAML + binary PGM beside it), each file atomically."""
    path = Path(path)
    grid = np.asarray(grid)
    if grid.ndim != 2:
        raise ValueError(f"grid must be 2-D, got shape {grid.shape}")
    pgm_path = path.with_suffix(".pgm")
    # map_server trinary mode: 254 free, 0 occupied, 205 unknown; image row 0 is the top (highest y).
    pixels = np.full(grid.shape, 205, dtype=np.uint8)
    pixels[grid == FREE] = 254
    pixels[grid == OCCUPIED] = 0
    header = f"P5\n{grid.shape[1]} {grid.shape[0]}\n255\n".encode()
    atomic_write(pgm_path, header + np.flipud(pixels).tobytes())
    meta = {
        "image": pgm_path.name,
        "mode": "trinary",
        "resolution": float(resolution),
        "origin": [float(v) for v in origin],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
    }
    if extra:
        meta.update(extra)
    atomic_write(path, yaml.safe_dump(meta, sort_keys=False).encode())
    return path


def read_map_yaml(path: str | os.PathLike, cell_size: float | None = None) -> MapFile:
    """A map_server map (YAML + PGM) as the world of a run, at `cell_size` (default: the file's resolution).

    The pixels are read as map_server reads them (`mode` trinary, scale or raw; `negate`; `free_thresh`,
    `occupied_thresh`): free, occupied or unknown. Then, each step said in `notes`:
    - resampled to `cell_size` when the file is finer (a whole number of pixels per cell): a cell is occupied
      if any of its pixels is, free only if all of them are, else unknown — a robot is never told a cell with a
      wall in it is passable, nor one that was never seen;
    - unknown cells are walls of the world (there is nothing there to explore);
    - only the largest 8-connected free region is kept (the robots start in it): SLAM specks and rooms cut off
      from it are filled, their sizes reported.
    Raises MapFileError naming the file and the problem.
    """
    path = Path(path)
    cells, resolution, origin = read_map_file(path)
    notes: list[str] = []
    target = resolution if cell_size is None else float(cell_size)
    if abs(target - resolution) > 1e-9 * target:
        factor = target / resolution
        if factor < 1 - 1e-9 or abs(factor - round(factor)) > 1e-6:
            raise MapFileError(f"{path}: resolution {resolution} m per pixel cannot be resampled to {target} m cells "
                               "(a cell must be a whole number of pixels; this map is "
                               f"{'coarser than the cell' if factor < 1 else f'{factor:.3f} pixels per cell'})")
        f = int(round(factor))
        h, w = cells.shape
        cells = resample(cells, f)
        notes.append(f"resampled {w} x {h} pixels of {resolution} m to {cells.shape[1]} x {cells.shape[0]} cells of "
                     f"{target} m ({f} x {f} pixels a cell: occupied if any pixel is, free only if all are)")
    unknown = int((cells == UNKNOWN).sum())
    if unknown:
        notes.append(f"{unknown} unknown cells ({unknown / cells.size:.0%}) are walls of the world")
    grid = np.where(cells == FREE, FREE, OCCUPIED).astype(np.int8)
    labels, count = free_regions(grid)
    if count == 0:
        raise MapFileError(f"{path}: the map has no free cell" + (f" at {target} m cells" if notes else ""))
    if count > 1:
        sizes = np.bincount(labels.ravel())[1:]
        dropped = sorted(sizes.tolist(), reverse=True)[1:]
        grid = keep_largest_free_region(grid)
        notes.append(f"kept the largest free region ({int(sizes.max())} cells); dropped {len(dropped)} not "
                     f"connected to it, of sizes {dropped[:8]}{' ...' if len(dropped) > 8 else ''}")
    check_map(grid, source=str(path))
    return MapFile(grid=grid, resolution=target, origin=origin, notes=tuple(notes))


def resample(cells: np.ndarray, f: int) -> np.ndarray:
    """Free / occupied / unknown pixels -> cells of f x f pixels (the edge padded with unknown): occupied if any
    pixel is, free if all are, else unknown."""
    h, w = cells.shape
    padded = np.full((-(-h // f) * f, -(-w // f) * f), UNKNOWN, dtype=np.int8)
    padded[:h, :w] = cells
    blocks = padded.reshape(padded.shape[0] // f, f, padded.shape[1] // f, f)
    out = np.full((blocks.shape[0], blocks.shape[2]), UNKNOWN, dtype=np.int8)
    out[(blocks == FREE).all(axis=(1, 3))] = FREE
    out[(blocks == OCCUPIED).any(axis=(1, 3))] = OCCUPIED
    return out


def read_map_file(path: Path) -> tuple[np.ndarray, float, tuple[float, float, float]]:
    """The cells of a map_server YAML + PGM as map_server reads them: (H, W) int8 FREE / OCCUPIED / UNKNOWN with
    row 0 at the bottom, the resolution and the origin. Raises MapFileError naming the file and the problem."""
    if not path.exists():
        raise MapFileError(f"{path}: no such map file")
    if not path.is_file():  # /dev/zero, a FIFO or a folder would be read without end (or not at all)
        raise MapFileError(f"{path}: not a regular file")
    if path.stat().st_size > MAX_YAML_BYTES:
        raise MapFileError(f"{path}: {path.stat().st_size} bytes is more than a map_server YAML has "
                           f"(at most {MAX_YAML_BYTES})")
    try:
        meta = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise MapFileError(f"{path}: no such map file") from None
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise MapFileError(f"{path}: not valid YAML ({exc})") from None
    if not isinstance(meta, dict):
        raise MapFileError(f"{path}: expected a YAML mapping with map_server keys")
    for key in ("image", "resolution", "origin"):
        if key not in meta:
            raise MapFileError(f"{path}: missing key {key!r}")
    try:
        resolution = float(meta["resolution"])
    except (TypeError, ValueError):
        raise MapFileError(f"{path}: resolution must be a number, got {meta['resolution']!r}") from None
    if not np.isfinite(resolution) or resolution <= 0:
        raise MapFileError(f"{path}: resolution must be positive, got {resolution}")
    origin = meta["origin"]
    if not (isinstance(origin, list) and len(origin) == 3 and all(isinstance(v, (int, float)) for v in origin)):
        raise MapFileError(f"{path}: origin must be [x, y, yaw], got {origin!r}")
    if not all(np.isfinite(float(v)) for v in origin):  # a NaN origin would put every pose nowhere
        raise MapFileError(f"{path}: origin must be finite numbers, got {origin!r}")
    negate = meta.get("negate", 0)
    if negate not in (0, 1) or isinstance(negate, float):
        raise MapFileError(f"{path}: negate must be 0 or 1, got {negate!r}")
    mode = meta.get("mode", "trinary")
    if mode not in MAP_MODES:
        raise MapFileError(f"{path}: mode must be one of {MAP_MODES}, got {mode!r}")
    free_t, occupied_t = _threshold(meta, "free_thresh", 0.196, path), _threshold(meta, "occupied_thresh", 0.65, path)
    if free_t > occupied_t:
        raise MapFileError(f"{path}: free_thresh {free_t} is above occupied_thresh {occupied_t}")
    pixels = _read_pgm(_image_path(path, meta["image"]))
    cells = np.full(pixels.shape, UNKNOWN, dtype=np.int8)
    if mode == "raw":  # the pixel value is the occupancy in percent; above 100 (e.g. 255) is unknown
        cells[pixels <= free_t * 100] = FREE
        cells[(pixels >= occupied_t * 100) & (pixels <= 100)] = OCCUPIED
    else:  # trinary and scale: the probability of occupancy from the brightness (darker is more occupied)
        p = pixels.astype(np.float64) / 255.0 if negate else (255.0 - pixels) / 255.0
        cells[p > occupied_t] = OCCUPIED
        cells[p < free_t] = FREE  # scale's in-between values are probabilities: neither free nor a wall, unknown
    grid: np.ndarray = np.flipud(cells).copy()
    x, y, yaw = (float(v) for v in origin)
    return grid, resolution, (x, y, yaw)


def _threshold(meta: dict, key: str, default: float, path: Path) -> float:
    value = meta.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
        raise MapFileError(f"{path}: {key} must be a number in [0, 1], got {value!r}")
    return float(value)


MAX_IMAGE_BYTES = 64 + 2 * 4 * MAX_MAP_CELLS  # a PGM of that many cells, P2 text included
MAX_YAML_BYTES = 64 * 1024  # a map_server YAML is a few lines


def _image_path(yaml_path: Path, image) -> Path:
    """The YAML's `image`, relative paths resolved against the YAML's folder; only a regular file of bounded size
    is accepted (not /dev/zero, a FIFO or a folder)."""
    if not isinstance(image, str) or not image.strip():
        raise MapFileError(f"{yaml_path}: image must be a file name, got {image!r}")
    target = (yaml_path.parent / image).resolve()
    if not target.exists():
        raise MapFileError(f"{yaml_path}: image file {image!r} not found")
    if not target.is_file():
        raise MapFileError(f"{yaml_path}: image {image!r} is not a regular file")
    if target.stat().st_size > MAX_IMAGE_BYTES:
        raise MapFileError(f"{yaml_path}: image {image!r} is {target.stat().st_size} bytes, more than a "
                           f"{MAX_MAP_CELLS}-cell map needs")
    return target


def _read_pgm(path: Path) -> np.ndarray:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise MapFileError(f"{path}: image file not found") from None
    tokens: list[bytes] = []
    i = 0
    magic_ok = data[:2] in (b"P5", b"P2")
    if not magic_ok:
        raise MapFileError(f"{path}: not a PGM image (expected the P5 or P2 magic)")
    # header: magic, width, height, maxval, separated by whitespace, '#' comments allowed
    while len(tokens) < 4 and i < len(data):
        c = data[i : i + 1]
        if c == b"#":
            while i < len(data) and data[i : i + 1] not in (b"\n", b"\r"):
                i += 1
        elif c.isspace():
            i += 1
        else:
            j = i
            while j < len(data) and not data[j : j + 1].isspace():
                j += 1
            tokens.append(data[i:j])
            i = j
    if len(tokens) < 4:
        raise MapFileError(f"{path}: truncated PGM header")
    try:
        width, height, maxval = int(tokens[1]), int(tokens[2]), int(tokens[3])
    except ValueError:
        raise MapFileError(f"{path}: malformed PGM header {tokens!r}") from None
    if width <= 0 or height <= 0 or not 0 < maxval < 256:
        raise MapFileError(f"{path}: unsupported PGM size {width}x{height} or maxval {maxval}")
    if width * height > MAX_MAP_CELLS:
        raise MapFileError(f"{path}: {width}x{height} cells is more than the {MAX_MAP_CELLS} a map may have")
    if tokens[0] == b"P5":
        body = data[i + 1 : i + 1 + width * height]
        if len(body) != width * height:
            raise MapFileError(f"{path}: PGM data holds {len(body)} bytes, expected {width}x{height}={width * height}")
        pixels: np.ndarray = np.frombuffer(body, dtype=np.uint8).reshape(height, width)
    else:
        values = data[i:].split()
        if len(values) != width * height:
            raise MapFileError(f"{path}: PGM holds {len(values)} values, expected {width * height}")
        pixels = np.array([int(v) for v in values], dtype=np.int64).reshape(height, width)
    return (pixels.astype(np.float64) * (255.0 / maxval)).round().astype(np.uint8)
