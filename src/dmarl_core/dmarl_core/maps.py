"""Ground-truth maps: seeded generation with connected free space, start positions, map_server files.

A map is an int8 array of shape (H, W) indexed [y, x], row 0 at the bottom, 0 free and 1 occupied.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from scipy import ndimage

from dmarl_core.fileio import atomic_write

from .cells import FREE, OCCUPIED, UNKNOWN
from .config import MAP_FAMILIES, MAX_MAP_CELLS, MAX_MAP_PIXELS, START_PLACEMENTS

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


SPECKLE_PIXELS = 4  # an occupied blob of at most this many pixels, smaller than a cell, is SLAM noise
CUT_OFF_LIMIT = 0.01  # the share of the file's reachable free area resampling may cut off (named) before refusing


def read_map_yaml(path: str | os.PathLike, cell_size: float | None = None) -> MapFile:
    """A map_server map (YAML + PGM) as the world of a run, at `cell_size` (default: the file's resolution).

    The pixels are read as map_server reads them (`mode` trinary, scale or raw; `negate`; `free_thresh`,
    `occupied_thresh`): free, occupied or unknown. Then, each step said in `notes`:
    - resampled to `cell_size` when the file is finer (any ratio: each cell takes the pixels under it), by the
      rule of `resample`: speckle is filtered, and a wall closes a cell where it crosses it, so a door stays a door;
    - unknown cells are walls of the world (there is nothing there to explore);
    - only the largest 8-connected free region is kept (the robots start in it). The free space the file itself
      marks reachable (its largest region of free pixels) is the world the user gave: a cell through which that
      space passes from a cut-off region is reopened (`reopen_passages`), the regions still dropped are named with
      their areas, and a map whose resampling would still cut off more than CUT_OFF_LIMIT of that space is
      refused, naming the cell size, rather than explored as a smaller world.
    The cell limit (MAX_MAP_CELLS) applies after resampling; the image may hold up to MAX_MAP_PIXELS pixels.
    Raises MapFileError naming the file and the problem.
    """
    path = Path(path)
    target = None if cell_size is None else float(cell_size)
    pixels, resolution, origin = read_map_file(path, cell_size=target)
    target = resolution if target is None else target
    notes: list[str] = []
    factor = pixels_per_cell(path, resolution, target)
    resampled = None
    if factor > 1:
        h, w = pixels.shape
        resampled = resample_map(np.asarray(pixels), factor)  # read_map_file's own array: filtered in place
        cells = resampled.cells
        side = f"{factor:g}" if factor == round(factor) else f"{factor:.3f}"
        notes.append(f"resampled {w} x {h} pixels of {resolution} m to {cells.shape[1]} x {cells.shape[0]} cells of "
                     f"{target} m ({side} pixels a side: {RESAMPLING_RULE}"
                     + (f"; {resampled.speckle} speckle pixels filtered" if resampled.speckle else "") + ")")
        if resampled.reopened:
            notes.append(f"reopened {resampled.reopened} cells through which the file's free space passes from a "
                         "region resampling had cut off (an opening narrower than a cell)")
    else:
        cells = np.ascontiguousarray(pixels)
    unknown = int((cells == UNKNOWN).sum())
    if unknown:
        notes.append(f"{unknown} unknown cells ({unknown / cells.size:.0%}) are walls of the world")
    grid = np.where(cells == FREE, FREE, OCCUPIED).astype(np.int8)
    has_reachable = None if resampled is None else resampled.has_reachable
    labels, count = free_regions(grid)
    if count == 0:
        raise MapFileError(f"{path}: the map has no free cell" + (f" at {target} m cells" if factor > 1 else ""))
    if count > 1:
        sizes = np.bincount(labels.ravel())
        sizes[0] = 0
        keep = int(np.argmax(sizes))
        order = [int(k) for k in np.argsort(-sizes) if k != keep and sizes[k] > 0]
        area = target * target
        cut = set() if has_reachable is None else set(np.unique(labels[has_reachable]).tolist()) - {0, keep}
        if resampled is not None:
            cut_cells = sorted((int(sizes[k]) for k in cut), reverse=True)
            cut_area, whole = sum(cut_cells) * area, resampled.reachable_pixels * resolution * resolution
            if cut_area > CUT_OFF_LIMIT * whole:
                raise MapFileError(
                    f"{path}: at {target} m cells, {cut_area:g} m² of the {whole:.1f} m² of free space the map "
                    f"marks reachable is cut off (regions of {cut_cells[:6]} cells behind openings narrower than a "
                    "cell); use a smaller cell_size")
        named = [f"{sizes[k] * area:g} m²" + (" reachable in the file" if k in cut else "") for k in order]
        grid[(labels != keep) & (grid == FREE)] = OCCUPIED
        notes.append(f"kept the largest free region ({int(sizes[keep])} cells, {sizes[keep] * area:g} m²); dropped "
                     f"{len(order)} not connected to it ({', '.join(named[:8])}{', ...' if len(order) > 8 else ''})")
    check_map(grid, source=str(path))
    return MapFile(grid=grid, resolution=target, origin=origin, notes=tuple(notes))


@dataclass(frozen=True)
class Resampled:
    """Pixels resampled to cells by the loader's rule (`resample_map`)."""

    cells: np.ndarray  # (H, W) int8 FREE / OCCUPIED / UNKNOWN
    speckle: int  # pixels filtered as speckle
    reopened: int  # cells reopened (`reopen_passages`)
    has_reachable: np.ndarray  # (H, W) bool: the cell holds pixels of the image's largest free region
    reachable_pixels: int  # the pixels of that region


def resample_map(pixels: np.ndarray, factor: float) -> Resampled:
    """The loader's whole rule on an image of FREE / OCCUPIED / UNKNOWN pixels the caller owns (speckle is
    filtered in it, in place): `remove_speckle`, `resample`, then `reopen_passages` against the image's largest
    free region. The map loader and the agent's goal interface (a SLAM map) both resample by it."""
    speckle = remove_speckle(pixels, min(SPECKLE_PIXELS, math.ceil(factor) - 1))
    reachable = _reachable_pixels(pixels)
    cells = resample(pixels, factor)
    has_reachable = _any_in_cells(reachable, factor, cells.shape)
    opened = reopen_passages(cells, reachable, factor, has_reachable)
    return Resampled(cells, speckle, opened, has_reachable, int(reachable.sum()))


RESAMPLING_RULE = ("occupied where a wall crosses it or fills half of it, free where free pixels outnumber unknown "
                   "ones, else unknown")


def pixels_per_cell(path: Path, resolution: float, cell_size: float) -> float:
    """How many pixels of `resolution` make one side of a `cell_size` cell (1 when they are the same size); a
    file coarser than the cell is refused (MapFileError)."""
    factor = cell_size / resolution
    if abs(factor - 1) <= 1e-9:
        return 1.0
    if factor < 1:
        raise MapFileError(f"{path}: resolution {resolution} m per pixel cannot be resampled to {cell_size} m cells "
                           "(the map is coarser than the cell)")
    return factor


def cells_for(pixels: int, factor: float) -> int:
    """How many cells of `factor` pixels cover `pixels` pixels (the last one padded with unknown)."""
    return max(1, math.ceil(pixels / factor - 1e-9))


def _cell_starts(cells: int, factor: float) -> np.ndarray:
    return np.floor(np.arange(cells) * factor + 0.5).astype(np.int64)


def cell_blocks(pixels: np.ndarray, factor: float, rows: slice, fill: int | bool) -> np.ndarray:
    """The pixels under each cell of the cell rows `rows`, as (rows, columns, F, F) blocks, F = ceil(factor): a
    cell takes the F pixels from the one nearest its lower edge on each axis (neighbouring cells share a pixel
    where the factor is not whole, so a wall on their border is in both); past the image, `fill`."""
    h, w = pixels.shape
    side = math.ceil(factor - 1e-9)
    ch, cw = cells_for(h, factor), cells_for(w, factor)
    ys = _cell_starts(ch, factor)[rows, None] + np.arange(side)
    xs = _cell_starts(cw, factor)[:, None] + np.arange(side)
    blocks = pixels[np.minimum(ys, h - 1)][:, :, np.minimum(xs, w - 1)]  # (rows, F, cw, F)
    outside = (ys >= h)[:, :, None, None] | (xs >= w)[None, None, :, :]
    if outside.any():
        blocks[outside] = fill
    return blocks.transpose(0, 2, 1, 3)


STRIP_PIXELS = 4 * 1024 * 1024  # pixels handled at once: resampling holds a few bytes per pixel of a strip


def _strips(h: int, w: int, factor: float):
    """Slices of cell rows, each covering about STRIP_PIXELS pixels."""
    ch, cw = cells_for(h, factor), cells_for(w, factor)
    side = math.ceil(factor - 1e-9)
    step = max(1, STRIP_PIXELS // (side * side * cw))
    for r0 in range(0, ch, step):
        yield slice(r0, min(ch, r0 + step))


def remove_speckle(pixels: np.ndarray, max_pixels: int) -> int:
    """Free, in place, every 8-connected blob of at most `max_pixels` occupied pixels (SLAM speckle: a robot's
    map marks a wall as a line, not as specks). Works in strips of rows, so that it holds only a strip's labels.
    Returns how many pixels it freed."""
    if max_pixels < 1:
        return 0
    h, w = pixels.shape
    rows = max(4 * max_pixels, STRIP_PIXELS // max(w, 1))
    halo = max_pixels + 1  # a blob that reaches past the halo is longer than max_pixels: not speckle
    freed = 0
    for y0 in range(0, h, rows):
        y1 = min(h, y0 + rows)
        top, bottom = max(0, y0 - halo), min(h, y1 + halo)
        labels, count = ndimage.label(pixels[top:bottom] == OCCUPIED, structure=EIGHT_CONNECTED)
        if count == 0:
            continue
        small = np.bincount(labels.ravel(), minlength=count + 1) <= max_pixels
        small[0] = False
        if top > 0:
            small[labels[0]] = False  # cut by the strip's edge: its size here is not its size
        if bottom < h:
            small[labels[-1]] = False
        core = small[labels[y0 - top : y1 - top]]
        freed += int(core.sum())
        pixels[y0:y1][core] = FREE
    return freed


def resample(pixels: np.ndarray, factor: float) -> np.ndarray:
    """Free / occupied / unknown pixels -> cells of `factor` pixels a side (`cell_blocks`; past the image,
    unknown):
    - occupied where a wall crosses the cell: one 8-connected run of its occupied pixels touches two of its sides
      (a wall along it, through it or around its corner), or half its pixels are occupied. A wall's end that only
      reaches into a cell (a door's jamb) leaves it free, so a door as wide as a cell stays open, while a wall of
      one pixel still closes every cell it passes through (moves are 8-directional: a gap would be a way through);
    - otherwise free where its free pixels outnumber its unknown ones (a SLAM map's unknown fringe along a wall
      does not close a room), else unknown."""
    h, w = pixels.shape
    out = np.empty((cells_for(h, factor), cells_for(w, factor)), dtype=np.int8)
    for rows in _strips(h, w, factor):
        out[rows] = _cells_of_blocks(cell_blocks(pixels, factor, rows, UNKNOWN))
    return out


def _cells_of_blocks(blocks: np.ndarray) -> np.ndarray:
    side = blocks.shape[2]
    free = (blocks == FREE).sum(axis=(2, 3))
    unknown = (blocks == UNKNOWN).sum(axis=(2, 3))
    occupied_count = side * side - free - unknown
    labels, count = _label_apart(blocks == OCCUPIED)
    sides = np.zeros(count + 1, dtype=np.uint8)
    for edge in (labels[:, :, :, 0], labels[:, :, :, -1], labels[:, :, 0, :], labels[:, :, -1, :]):
        touched = np.zeros(count + 1, dtype=np.uint8)
        touched[edge.ravel()] = 1
        sides += touched
    crossing = sides >= 2
    crossing[0] = False
    occupied = crossing[labels].any(axis=(2, 3)) | (2 * occupied_count >= side * side)
    return np.where(occupied, OCCUPIED, np.where(free > unknown, FREE, UNKNOWN)).astype(np.int8)


def _label_apart(mask: np.ndarray) -> tuple[np.ndarray, int]:
    """8-connected labels of a (rows, cols, F, F) mask, each block on its own (the blocks laid out with an empty
    one-pixel border each, labelled at once)."""
    rows, cw, side = mask.shape[0], mask.shape[1], mask.shape[2]
    framed = np.zeros((rows, cw, side + 2, side + 2), dtype=bool)
    framed[:, :, 1:-1, 1:-1] = mask
    labels, count = ndimage.label(framed.transpose(0, 2, 1, 3).reshape(rows * (side + 2), cw * (side + 2)),
                                  structure=EIGHT_CONNECTED)
    inner = labels.reshape(rows, side + 2, cw, side + 2).transpose(0, 2, 1, 3)[:, :, 1:-1, 1:-1]
    return inner, int(count)


def _reachable_pixels(pixels: np.ndarray) -> np.ndarray:
    """The free pixels of the file's largest 8-connected free region: the space its author marks reachable."""
    labels, count = ndimage.label(pixels == FREE, structure=EIGHT_CONNECTED)
    if count == 0:
        return np.zeros(pixels.shape, dtype=bool)
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    return labels == int(np.argmax(sizes))


def _any_in_cells(mask: np.ndarray, factor: float, shape: tuple[int, int]) -> np.ndarray:
    out = np.zeros(shape, dtype=bool)
    for rows in _strips(mask.shape[0], mask.shape[1], factor):
        out[rows] = cell_blocks(mask, factor, rows, False).any(axis=(2, 3))
    return out


def reopen_passages(grid: np.ndarray, reachable: np.ndarray, factor: float, has_reachable: np.ndarray,
                    rounds: int = 200) -> int:
    """Free, in place, the cells not free (walls or unknown) through which the file's reachable free pixels connect
    a cut-off region of free cells to the largest one (pillars or jambs that fill part of each cell of a gap
    narrower than a cell). A cell is opened only where its own free pixels join a pixel of the cut-off region to
    one of the largest region, every other cell around it left out. Returns how many cells it opened."""
    ch, cw = grid.shape
    opened = 0
    for _ in range(rounds):
        labels, count = free_regions(grid)
        if count <= 1:
            break
        sizes = np.bincount(labels.ravel())
        sizes[0] = 0
        keep = int(np.argmax(sizes))
        cut = np.isin(labels, list(set(np.unique(labels[has_reachable]).tolist()) - {0, keep}))
        if not cut.any():
            break
        near_keep = ndimage.binary_dilation(labels == keep, structure=EIGHT_CONNECTED)
        near_cut = ndimage.binary_dilation(cut, structure=EIGHT_CONNECTED)
        candidates = np.argwhere((grid != FREE) & near_keep & near_cut & has_reachable)
        found = False
        for y, x in candidates:
            y0, y1, x0, x1 = max(0, y - 1), min(ch, y + 2), max(0, x - 1), min(cw, x + 2)
            role = np.where(labels[y0:y1, x0:x1] == keep, 1, np.where(cut[y0:y1, x0:x1], 2, 0))
            role[y - y0, x - x0] = 3
            blocks = cell_blocks(reachable, factor, slice(y0, y1), False)[:, x0:x1]  # (3, 3, F, F) at most
            side = blocks.shape[2]
            mosaic = blocks.transpose(0, 2, 1, 3).reshape(blocks.shape[0] * side, blocks.shape[1] * side)
            roles = np.kron(role, np.ones((side, side), np.int8))
            joined, _ = ndimage.label(mosaic & (roles > 0), structure=EIGHT_CONNECTED)
            if (set(np.unique(joined[roles == 1])) & set(np.unique(joined[roles == 2]))) - {0}:
                grid[y, x] = FREE
                opened += 1
                found = True
                break  # the regions changed: label them again
        if not found:
            break
    return opened


def read_map_file(path: Path, cell_size: float | None = None) -> tuple[np.ndarray, float, tuple[float, float, float]]:
    """The pixels of a map_server YAML + PGM as map_server reads them: (H, W) int8 FREE / OCCUPIED / UNKNOWN with
    row 0 at the bottom (a view of the one array it makes: a P5 image is read through a memory map), the
    resolution and the origin. With `cell_size`, the cell limit is checked for that cell size before the image is
    read. Raises MapFileError naming the file and the problem."""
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
    factor = 1.0 if cell_size is None else pixels_per_cell(path, resolution, cell_size)
    pixels, maxval = _read_pgm(_image_path(path, meta["image"]), factor)
    # one class per pixel value, then one lookup: the image is never held as floats
    value = np.minimum(np.arange(256), maxval).astype(np.float64) * (255.0 / maxval)
    value = value.round()
    kinds = np.full(256, UNKNOWN, dtype=np.int8)
    if mode == "raw":  # the pixel value is the occupancy in percent; above 100 (e.g. 255) is unknown
        kinds[value <= free_t * 100] = FREE
        kinds[(value >= occupied_t * 100) & (value <= 100)] = OCCUPIED
    else:  # trinary and scale: the probability of occupancy from the brightness (darker is more occupied)
        p = value / 255.0 if negate else (255.0 - value) / 255.0
        kinds[p > occupied_t] = OCCUPIED
        kinds[p < free_t] = FREE  # scale's in-between values are probabilities: neither free nor a wall, unknown
    cells: np.ndarray = np.flipud(kinds[pixels])
    x, y, yaw = (float(v) for v in origin)
    return cells, resolution, (x, y, yaw)


def _threshold(meta: dict, key: str, default: float, path: Path) -> float:
    value = meta.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
        raise MapFileError(f"{path}: {key} must be a number in [0, 1], got {value!r}")
    return float(value)


MAX_HEADER_BYTES = 64 * 1024  # a PGM header with its comments
MAX_TEXT_PIXELS = 10**7  # a P2 (text) image is parsed in memory: at most this many values
MAX_YAML_BYTES = 64 * 1024  # a map_server YAML is a few lines


def _image_path(yaml_path: Path, image) -> Path:
    """The YAML's `image`, relative paths resolved against the YAML's folder; only a regular file is accepted
    (not /dev/zero, a FIFO or a folder)."""
    if not isinstance(image, str) or not image.strip():
        raise MapFileError(f"{yaml_path}: image must be a file name, got {image!r}")
    target = (yaml_path.parent / image).resolve()
    if not target.exists():
        raise MapFileError(f"{yaml_path}: image file {image!r} not found")
    if not target.is_file():
        raise MapFileError(f"{yaml_path}: image {image!r} is not a regular file")
    return target


def _read_pgm(path: Path, factor: float = 1.0) -> tuple[np.ndarray, int]:
    """The image's values (H, W) uint8, row 0 at the top as the file holds it, and its maxval. A P5 image is a
    read-only memory map of the file (no copy); its size is checked against MAX_MAP_PIXELS and, in cells of
    `factor` pixels a side, against MAX_MAP_CELLS before anything is read."""
    size = path.stat().st_size
    with open(path, "rb") as stream:
        head = stream.read(MAX_HEADER_BYTES)
    if head[:2] not in (b"P5", b"P2"):
        raise MapFileError(f"{path}: not a PGM image (expected the P5 or P2 magic)")
    tokens: list[bytes] = []
    i = 0
    # header: magic, width, height, maxval, separated by whitespace, '#' comments allowed
    while len(tokens) < 4 and i < len(head):
        c = head[i : i + 1]
        if c == b"#":
            while i < len(head) and head[i : i + 1] not in (b"\n", b"\r"):
                i += 1
        elif c.isspace():
            i += 1
        else:
            j = i
            while j < len(head) and not head[j : j + 1].isspace():
                j += 1
            tokens.append(head[i:j])
            i = j
    if len(tokens) < 4 or i >= len(head) and len(head) == MAX_HEADER_BYTES:
        raise MapFileError(f"{path}: truncated PGM header")
    try:
        width, height, maxval = int(tokens[1]), int(tokens[2]), int(tokens[3])
    except ValueError:
        raise MapFileError(f"{path}: malformed PGM header {tokens!r}") from None
    if width <= 0 or height <= 0 or not 0 < maxval < 256:
        raise MapFileError(f"{path}: unsupported PGM size {width}x{height} or maxval {maxval}")
    if width * height > MAX_MAP_PIXELS:
        raise MapFileError(f"{path}: {width}x{height} pixels is more than the {MAX_MAP_PIXELS} an image may have")
    cells = cells_for(width, factor) * cells_for(height, factor)
    if cells > MAX_MAP_CELLS:
        raise MapFileError(f"{path}: {width}x{height} pixels make {cells} cells"
                           + (f" of {factor:.3g} pixels a side" if factor > 1 else "")
                           + f", more than the {MAX_MAP_CELLS} a map may have")
    if tokens[0] == b"P5":
        offset = i + 1
        if size - offset < width * height:
            raise MapFileError(f"{path}: PGM data holds {max(0, size - offset)} bytes, expected "
                               f"{width}x{height}={width * height}")
        pixels: np.ndarray = np.memmap(path, dtype=np.uint8, mode="r", offset=offset, shape=(height, width))
        return pixels, maxval
    if width * height > MAX_TEXT_PIXELS or size > MAX_HEADER_BYTES + 4 * width * height:
        raise MapFileError(f"{path}: a text (P2) PGM may hold at most {MAX_TEXT_PIXELS} pixels of up to 3 digits; "
                           "use a binary (P5) image")
    values = path.read_bytes()[i:].split()
    if len(values) != width * height:
        raise MapFileError(f"{path}: PGM holds {len(values)} values, expected {width * height}")
    try:
        parsed = np.array([int(v) for v in values], dtype=np.int64)
    except ValueError:
        raise MapFileError(f"{path}: a P2 value is not a number") from None
    if parsed.min() < 0 or parsed.max() > maxval:
        raise MapFileError(f"{path}: a P2 value is outside 0..{maxval}")
    return parsed.astype(np.uint8).reshape(height, width), maxval
