"""A real-time world for the goal interface, in simulated seconds: robots with continuous positions that drive at a
speed toward their goals along a path planned on their own map (a stand-in for nav2), see a disc in which walls
occlude (a stand-in for a lidar), and build their own map from those scans at the map's resolution (a stand-in for
SLAM). Map exchange is the radio's: a robot hears a teammate's pose and shared map only within `comm_range`.

Planning: a shortest 8-connected path over the pixels that the robot's own map does not know as walls (no corner
cut between two of them); where a pixel turns out to be a wall the robot stops before it, and its next goal (or the
same one again) is planned on the map that now holds it.
Coverage is of the free pixels the map marks reachable (its largest free region), known to any robot.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numba
import numpy as np
from scipy import ndimage

from dmarl_core.cells import FREE, OCCUPIED, UNKNOWN
from dmarl_core.maps import EIGHT_CONNECTED, read_map_file, read_map_yaml, sample_starts

UNSEEN, SEEN_FREE, SEEN_WALL = -1, 0, 100  # a robot's map, as an OccupancyGrid holds it


@dataclass(frozen=True)
class RealtimeSettings:
    """The robots and the radio of a real-time world (metres, seconds)."""

    speed: float = 0.5
    """how fast a robot drives"""
    sense_range: float = 3.0
    """radius of the disc a robot sees (walls occlude)"""
    comm_range: float = 5.0
    """robots within this distance hear each other (r_c)"""
    dt: float = 0.1
    """simulated seconds per tick"""
    target: float = 0.9
    """the share of the reachable free space known to the team that ends a run"""
    horizon: float = 3600.0
    """simulated seconds before a run counts as failed"""

    def __post_init__(self) -> None:
        for name in ("speed", "sense_range", "comm_range", "dt", "horizon"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 < self.target <= 1:
            raise ValueError(f"target must be in (0, 1], got {self.target}")


@dataclass
class Robot:
    x: float
    y: float
    path: deque = field(default_factory=deque)  # points (x, y) still to drive through: pixel centres, the goal
    distance: float = 0.0
    goals: int = 0
    stops: int = 0  # times it stopped before a wall its map did not know
    trajectory: list = field(default_factory=list)


class RealtimeWorld:
    """Robots on a map of free pixels (bool (h, w), row 0 at the bottom) at `resolution`, origin (x, y)."""

    def __init__(self, free: np.ndarray, resolution: float, origin: tuple[float, float], cell_size: float,
                 starts: list[tuple[float, float]], settings: RealtimeSettings = RealtimeSettings()):
        self.free, self.res, self.origin, self.cell = free, resolution, origin, cell_size
        self.settings = settings
        labels, count = ndimage.label(free, structure=EIGHT_CONNECTED)
        if count == 0:
            raise ValueError("the map has no free pixel")
        sizes = np.bincount(labels.ravel())
        sizes[0] = 0
        self.reachable = labels == int(np.argmax(sizes))
        self.reachable_pixels = int(self.reachable.sum())
        self.robots = [Robot(x, y) for x, y in starts]
        for r in self.robots:
            if not self._free_at(r.x, r.y):
                raise ValueError(f"a robot starts at ({r.x:.2f}, {r.y:.2f}), not on free space")
        self.seen = np.full((len(starts), *free.shape), UNSEEN, dtype=np.int8)
        steps = max(1, int(settings.sense_range / resolution))
        angles = np.linspace(0, 2 * np.pi, max(64, 8 * steps), endpoint=False)
        radii = np.arange(1, steps + 1)
        self.rays = np.stack([np.sin(angles)[:, None] * radii, np.cos(angles)[:, None] * radii], -1)
        self.t = 0.0
        self.team_seen = np.zeros(free.shape, dtype=bool)
        for k in range(len(starts)):
            self.scan(k)

    # ------------------------------------------------------------------ geometry

    def _pixel(self, x: float, y: float) -> tuple[int, int]:
        return int(math.floor((y - self.origin[1]) / self.res)), int(math.floor((x - self.origin[0]) / self.res))

    def _free_at(self, x: float, y: float) -> bool:
        py, px = self._pixel(x, y)
        return 0 <= py < self.free.shape[0] and 0 <= px < self.free.shape[1] and bool(self.free[py, px])

    def _segment_free(self, x0: float, y0: float, x1: float, y1: float) -> bool:
        """Every pixel the straight line from (x0, y0) to (x1, y1) crosses is free (checked every half pixel)."""
        n = max(1, int(math.ceil(2 * math.hypot(x1 - x0, y1 - y0) / self.res)))
        f = np.linspace(0.0, 1.0, n + 1)
        py = np.floor((y0 + (y1 - y0) * f - self.origin[1]) / self.res).astype(np.int64)
        px = np.floor((x0 + (x1 - x0) * f - self.origin[0]) / self.res).astype(np.int64)
        h, w = self.free.shape
        if (py < 0).any() or (py >= h).any() or (px < 0).any() or (px >= w).any():
            return False
        return bool(self.free[py, px].all())

    # ------------------------------------------------------------------ sensing

    def scan(self, k: int) -> None:
        """Robot k sees the disc around it up to the first wall along each ray."""
        r = self.robots[k]
        h, w = self.free.shape
        py, px = (r.y - self.origin[1]) / self.res, (r.x - self.origin[0]) / self.res
        ys = np.floor(py + self.rays[..., 0]).astype(np.int64)
        xs = np.floor(px + self.rays[..., 1]).astype(np.int64)
        inside = (ys >= 0) & (ys < h) & (xs >= 0) & (xs < w)
        cy, cx = np.clip(ys, 0, h - 1), np.clip(xs, 0, w - 1)
        blocked = ~self.free[cy, cx] | ~inside
        before = np.cumsum(blocked, axis=1) - blocked
        visible = inside & (before == 0)
        vy, vx = cy[visible], cx[visible]
        self.seen[k, vy, vx] = np.where(self.free[vy, vx], SEEN_FREE, SEEN_WALL)
        self.team_seen[vy, vx] |= self.free[vy, vx]
        oy, ox = int(math.floor(py)), int(math.floor(px))
        if 0 <= oy < h and 0 <= ox < w:
            self.seen[k, oy, ox] = SEEN_FREE
            self.team_seen[oy, ox] = True

    def coverage(self) -> float:
        """Share of the reachable free pixels that some robot has seen."""
        return float((self.team_seen & self.reachable).sum() / self.reachable_pixels)

    # ------------------------------------------------------------------ driving

    def set_goal(self, k: int, x: float, y: float) -> bool:
        """A new goal for robot k: its path planned (`plan`); False (the robot stays) if there is none."""
        self.robots[k].goals += 1
        return self.plan(k, x, y)

    def plan(self, k: int, x: float, y: float) -> bool:
        """Plan robot k's path to (x, y) over the pixels its own map does not know as walls (as nav2 plans again on
        a map that changed); False (the robot stays) if there is none."""
        r = self.robots[k]
        (sy, sx), (gy, gx) = self._pixel(r.x, r.y), self._pixel(x, y)
        h, w = self.free.shape
        if not (0 <= gy < h and 0 <= gx < w and 0 <= sy < h and 0 <= sx < w):
            r.path.clear()
            return False
        path = _bfs_path(self.seen[k] != SEEN_WALL, sy, sx, gy, gx)
        if len(path) == 0:
            r.path.clear()
            return False
        ox, oy = self.origin
        r.path = deque([(ox + (px + 0.5) * self.res, oy + (py + 0.5) * self.res) for py, px in path[1:-1]]
                       + [(x, y)])
        return True

    def tick(self) -> None:
        """Every robot drives speed x dt along its path (stopping before a wall pixel) and scans."""
        s = self.settings
        for k, r in enumerate(self.robots):
            budget = s.speed * s.dt
            moved = False
            while r.path and budget > 1e-9:
                cx, cy = r.path[0]
                if not self._free_at(cx, cy):  # a wall its map did not know: stop before it
                    r.stops += 1
                    r.path.clear()
                    break
                dx, dy = cx - r.x, cy - r.y
                d = math.hypot(dx, dy)
                step = min(d, budget)
                if d > 1e-9:
                    r.x, r.y = r.x + dx * step / d, r.y + dy * step / d
                budget -= step
                r.distance += step
                moved = True
                if step >= d - 1e-9:
                    r.path.popleft()
            if moved:
                self.scan(k)
            r.trajectory.append((round(r.x, 3), round(r.y, 3)))
        self.t += s.dt

    def idle(self, k: int) -> bool:
        return not self.robots[k].path

    def own_map(self, k: int) -> np.ndarray:
        """Robot k's map in the project's cell values (FREE / OCCUPIED / UNKNOWN), pixel for pixel."""
        seen = self.seen[k]
        return np.where(seen == SEEN_FREE, FREE, np.where(seen == SEEN_WALL, OCCUPIED, UNKNOWN)).astype(np.int8)

    def team_map(self) -> np.ndarray:
        """What the team knows together: free where a robot saw free, a wall where one saw a wall, else unknown."""
        return np.where((self.seen == SEEN_FREE).any(0), FREE,
                        np.where((self.seen == SEEN_WALL).any(0), OCCUPIED, UNKNOWN)).astype(np.int8)

    def in_range(self) -> np.ndarray:
        """(N, N) bool: robots that hear each other now."""
        xy = np.array([(r.x, r.y) for r in self.robots])
        d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
        return d <= self.settings.comm_range


@numba.njit(cache=True)
def _bfs_path(passable: np.ndarray, sy: int, sx: int, gy: int, gx: int) -> np.ndarray:
    """A shortest 8-connected path over passable pixels, no diagonal step between two that are not: (n, 2) [y, x]
    from start to goal, or (0, 2) where there is none."""
    h, w = passable.shape
    parent = np.full(h * w, -1, np.int64)
    queue = np.empty(h * w, np.int64)
    start, goal = sy * w + sx, gy * w + gx
    parent[start] = start
    queue[0] = start
    head, tail = 0, 1
    while head < tail:
        c = queue[head]
        head += 1
        if c == goal:
            break
        cy, cx = c // w, c % w
        for dy in range(-1, 2):
            for dx in range(-1, 2):
                ny, nx = cy + dy, cx + dx
                if (dy == 0 and dx == 0) or ny < 0 or ny >= h or nx < 0 or nx >= w:
                    continue
                n = ny * w + nx
                if parent[n] >= 0 or not passable[ny, nx]:
                    continue
                if dy != 0 and dx != 0 and not (passable[cy, nx] and passable[ny, cx]):
                    continue
                parent[n] = c
                queue[tail] = n
                tail += 1
    if parent[goal] < 0:
        return np.empty((0, 2), np.int64)
    n_steps = 1
    c = goal
    while c != start:
        c = parent[c]
        n_steps += 1
    out = np.empty((n_steps, 2), np.int64)
    c = goal
    for i in range(n_steps - 1, -1, -1):
        out[i, 0], out[i, 1] = c // w, c % w
        c = parent[c]
    return out


def starts_for(map_path, agents: int, cell_size: float, comm_range: float, seed: int) -> list[tuple[float, float]]:
    """Clustered start points (within r_c / 2 of one another, as robots leave a base): free pixels nearest the
    centres of the start cells `sample_starts` draws on the map's world at `cell_size`."""
    world = read_map_yaml(map_path, cell_size)
    pixels, res, (ox, oy, _) = read_map_file(map_path)
    free = np.asarray(pixels) == FREE
    cells = sample_starts(np.random.default_rng(seed), world.grid, agents, "clustered", comm_range / cell_size)
    ys, xs = np.nonzero(free)
    out = []
    for cy, cx in cells:
        x, y = ox + (cx + 0.5) * cell_size, oy + (cy + 0.5) * cell_size
        k = int(np.argmin((ox + (xs + 0.5) * res - x) ** 2 + (oy + (ys + 0.5) * res - y) ** 2))
        out.append((float(ox + (xs[k] + 0.5) * res), float(oy + (ys[k] + 0.5) * res)))
    return out
