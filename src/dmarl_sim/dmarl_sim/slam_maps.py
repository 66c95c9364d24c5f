"""Maps as a robot's SLAM leaves them, for tests and figures: fine pixels (0.05 m), walls two pixels thick, doors
about 1.2 m wide, unknown blobs inside rooms, an unknown margin outside the building, and speckle (single occupied
pixels of sensor noise). Every free pixel of a generated building is reachable from every other one (doors),
so whatever the map loader keeps of it at a coarser cell is measured against that whole.

Pixels are int8 FREE / OCCUPIED / UNKNOWN, (H, W) indexed [y, x] with row 0 at the bottom (`dmarl_core.maps`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dmarl_core.cells import FREE, OCCUPIED, UNKNOWN


@dataclass(frozen=True)
class SlamStyle:
    """How a generated SLAM-style map looks (lengths in metres unless named in pixels)."""

    width_px: int = 600
    """image width in pixels"""
    height_px: int = 600
    """image height in pixels"""
    resolution: float = 0.05
    """metres per pixel"""
    wall_px: int = 2
    """wall thickness in pixels"""
    door: float = 1.2
    """door width"""
    room: tuple[float, float] = (3.0, 8.0)
    """a room is split while its longer side exceeds the second value, never into parts under the first"""
    margin_px: int = 20
    """unknown pixels around the building"""
    blobs: int = 8
    """unknown blobs (unmapped spots inside rooms)"""
    blob_radius: tuple[float, float] = (0.2, 0.6)
    """radius range of a blob"""
    speckle: float = 0.002
    """share of free pixels turned into single occupied specks"""


def slam_style_map(rng: np.random.Generator, style: SlamStyle = SlamStyle()) -> np.ndarray:
    """A building of rooms split recursively, one door in each wall, as SLAM would map it (see the module)."""
    h, w, t, m = style.height_px, style.width_px, style.wall_px, style.margin_px
    if min(h, w) < 2 * m + 4 * t + 10:
        raise ValueError(f"a {w} x {h}-pixel image is too small for a margin of {m} and walls of {t} pixels")
    door = max(1, round(style.door / style.resolution))
    room_min, room_max = (round(r / style.resolution) for r in style.room)
    pixels = np.full((h, w), UNKNOWN, dtype=np.int8)
    pixels[m : h - m, m : w - m] = OCCUPIED
    pixels[m + t : h - m - t, m + t : w - m - t] = FREE
    doors: list[tuple[int, int, int, int]] = []  # (y0, y1, x0, x1) pixel boxes of the openings
    stack = [(m + t, h - m - t, m + t, w - m - t)]  # free interiors (y0, y1, x0, x1), end exclusive
    while stack:
        y0, y1, x0, x1 = stack.pop()
        tall = (y1 - y0) >= (x1 - x0)
        length = (y1 - y0) if tall else (x1 - x0)
        if length <= room_max or length < 2 * room_min + t:
            continue
        for _ in range(20):  # a wall position that does not end in a door of the walls around
            cut = int(rng.integers(room_min, length - room_min - t + 1))
            if tall:
                wall = (y0 + cut, y0 + cut + t, x0 - t, x1 + t)
            else:
                wall = (y0 - t, y1 + t, x0 + cut, x0 + cut + t)
            if not any(_overlap(wall, d) for d in doors):
                break
        else:
            continue
        wy0, wy1, wx0, wx1 = wall
        pixels[wy0:wy1, wx0:wx1] = OCCUPIED
        span = (x1 - x0) if tall else (y1 - y0)
        width = min(door, span - 2)
        at = int(rng.integers(1, span - width)) if span - width > 1 else 0
        if tall:
            opening = (wy0, wy1, x0 + at, x0 + at + width)
            stack += [(y0, wy0, x0, x1), (wy1, y1, x0, x1)]
        else:
            opening = (y0 + at, y0 + at + width, wx0, wx1)
            stack += [(y0, y1, x0, wx0), (y0, y1, wx1, x1)]
        pixels[opening[0] : opening[1], opening[2] : opening[3]] = FREE
        doors.append(opening)
    _add_blobs(rng, pixels, style, doors)
    flat = pixels.reshape(-1)  # speckle: random pixels, those that are free become specks
    drawn = rng.integers(0, flat.size, size=int(rng.binomial(flat.size, style.speckle)))
    flat[drawn[flat[drawn] == FREE]] = OCCUPIED
    return pixels


def _overlap(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> bool:
    return a[0] < b[1] and b[0] < a[1] and a[2] < b[3] and b[2] < a[3]


def _add_blobs(rng: np.random.Generator, pixels: np.ndarray, style: SlamStyle, doors: list) -> None:
    """Unknown discs on free space, none within a door's width of a door (they never close one)."""
    h, w = pixels.shape
    door_px = style.door / style.resolution
    placed = 0
    for _ in range(50 * style.blobs):
        if placed == style.blobs:
            break
        r = rng.uniform(*style.blob_radius) / style.resolution
        cy, cx = int(rng.integers(0, h)), int(rng.integers(0, w))
        if pixels[cy, cx] != FREE:
            continue
        if any(np.hypot(cy - (d[0] + d[1]) / 2, cx - (d[2] + d[3]) / 2) < r + 2 * door_px for d in doors):
            continue
        y0, y1, x0, x1 = max(0, int(cy - r)), min(h, int(cy + r) + 1), max(0, int(cx - r)), min(w, int(cx + r) + 1)
        ys, xs = np.mgrid[y0:y1, x0:x1]
        window = pixels[y0:y1, x0:x1]
        window[((ys - cy) ** 2 + (xs - cx) ** 2 <= r * r) & (window == FREE)] = UNKNOWN
        placed += 1
