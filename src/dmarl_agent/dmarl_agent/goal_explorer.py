"""The goal interface's brain, without DDS: a robot's SLAM map and pose in, a navigation goal out, decided by a
frontier model at its own pace (`goal_node` wires it to topics).

Cells: the map is resampled to the policy's cell size by the map loader's rule (`dmarl_core.maps.resample_map`)
on a lattice fixed in the map frame — cell [I, J] covers x in [J c, (J + 1) c), y in [I c, (I + 1) c) — so the
maps of a robot's growing SLAM and of its teammates line up cell for cell. The explorer works on a canvas, the
bounding box of every map it holds, which only grows (the model's memory moves with it, `FrontierMemory.
move_canvas`). Its global map is the union (Eq. 1) of its own map and the last map each teammate shared; its
transmission map marks itself and the teammates whose pose it heard lately (the radio carries only those in
range). Each decision is the deployed frontier policy's (`policy.act_frontier`): a target held, a new target (a
known free cell next to unknown space: the goal), stay (the goal held), or comm (share the map now).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from dmarl_core.cells import AGENT_IN_RANGE, FREE, NO_AGENT, OCCUPIED, UNKNOWN
from dmarl_core.maps import MAX_MAP_CELLS, resample_map
from dmarl_core.masks import action_mask

from .frontier import Candidates, FrontierMemory
from .frontier_layout import COMM_CHOICE, HOLD_CHOICE, MAX_CANDIDATES, STAY_CHOICE
from .policy import Draws, FrontierPolicy, FrontierView, act_frontier, carry_out, frontier_options

# nav_msgs/OccupancyGrid values are occupancy percentages (-1 unknown): map_server's default thresholds
FREE_BELOW, OCCUPIED_ABOVE = 19.6, 65.0
MAX_MAP_PIXELS = 4000 * 4000 * 4  # a SLAM map as large as this is resampled; a larger one is refused
NEAR_FREE_CELLS = 2  # a robot whose own cell is not free (a wall cell beside it) plans from a free cell this near


# goal-publishing baselines on the same candidates: explore_lite's rule (the nearest frontier), and the utility
# pick (MinPos's rank, then distance - GAIN_WEIGHT x unknown cells around it: the `minpos-gain` baseline's rule);
# both share their map whenever a teammate is in range, as a team with a map-merging node would
GOAL_RULES = ("nearest-frontier", "minpos-gain")
RULE_ALIASES = {"frontier": "nearest-frontier"}  # explore_lite's rule, by the baselines' name for it
RULE_MODEL = "case5_mates"  # the network whose candidates a goal rule chooses among (the choice is the rule's)


def goal_rule_of(policy: str) -> str | None:
    """The goal rule a policy name names (one of GOAL_RULES, or an alias of one); None for a model."""
    name = RULE_ALIASES.get(policy, policy)
    return name if name in GOAL_RULES else None


def rule_choice(rule: str, cand: Candidates) -> int:
    """The candidate a goal rule takes (STAY_CHOICE where none is valid)."""
    valid = cand.valid[0].numpy()
    if not valid.any():
        return STAY_CHOICE
    if rule == "minpos-gain" and valid[MAX_CANDIDATES - 1]:
        return MAX_CANDIDATES - 1
    cells = cand.cells[0].numpy()
    dist = np.where(valid, cand.dist[0][cells[:, 0], cells[:, 1]], np.inf)
    return int(np.argmin(dist))


class MapError(ValueError):
    """A map the goal interface cannot use; the message says why."""


@dataclass(frozen=True)
class MapImage:
    """An OccupancyGrid as arrays: values (h, w) int8 in -1..100, row 0 at the origin; the frame it is in."""

    values: np.ndarray
    resolution: float
    origin: tuple[float, float]
    frame: str = "map"


def check_map_image(width: int, height: int, resolution: float, origin: tuple[float, float, float],
                    data_len: int) -> None:
    """Raise MapError naming what makes an OccupancyGrid unusable (before its data is converted)."""
    if width <= 0 or height <= 0:
        raise MapError(f"a map of {width} x {height} cells is empty")
    if data_len != width * height:
        raise MapError(f"the map's data holds {data_len} values, its info says {width} x {height}")
    if width * height > MAX_MAP_PIXELS:
        raise MapError(f"a map of {width} x {height} cells is more than the {MAX_MAP_PIXELS} the goal interface "
                       "resamples")
    if not (math.isfinite(resolution) and resolution > 0):
        raise MapError(f"the map's resolution must be a positive number, got {resolution}")
    if not all(math.isfinite(v) for v in origin):
        raise MapError(f"the map's origin must be finite, got {origin}")
    if abs(origin[2]) > 1e-6:
        raise MapError(f"the map's origin is rotated (yaw {origin[2]:.3f} rad); only an axis-aligned map frame is "
                       "supported")


@dataclass
class CellMap:
    """Cells FREE / OCCUPIED / UNKNOWN on the lattice, with the lattice index of their cell [0, 0]."""

    cells: np.ndarray
    corner: tuple[int, int]  # (I, J) of cells[0, 0]

    @property
    def end(self) -> tuple[int, int]:
        return self.corner[0] + self.cells.shape[0], self.corner[1] + self.cells.shape[1]


def cells_of_image(image: MapImage, cell_size: float) -> CellMap:
    """The map resampled to cells of `cell_size` on the lattice (the loader's rule; finer than the map: refused)."""
    r, c = image.resolution, cell_size
    if r > c * (1 + 1e-9):
        raise MapError(f"the map's resolution {r} m is coarser than the policy's {c} m cells")
    kinds = np.full(256, UNKNOWN, dtype=np.int8)  # value (as uint8: -1 is 255) -> cell kind
    percent = np.arange(256)
    kinds[(percent < FREE_BELOW)] = FREE
    kinds[(percent > OCCUPIED_ABOVE) & (percent <= 100)] = OCCUPIED
    ox, oy = image.origin
    i0, j0 = math.floor(oy / c + 1e-9), math.floor(ox / c + 1e-9)
    pad_y, pad_x = round((oy - i0 * c) / r), round((ox - j0 * c) / r)  # unknown pixels down to the lattice line
    h, w = image.values.shape
    factor = c / r
    if math.ceil((pad_y + h) / factor) * math.ceil((pad_x + w) / factor) > MAX_MAP_CELLS:
        raise MapError(f"a map of {w} x {h} pixels of {r} m is more than {MAX_MAP_CELLS} cells of {c} m")
    pixels = np.full((pad_y + h, pad_x + w), UNKNOWN, dtype=np.int8)
    pixels[pad_y:, pad_x:] = kinds[image.values.view(np.uint8)]
    cells = pixels if abs(factor - 1) <= 1e-9 else resample_map(pixels, factor).cells
    return CellMap(cells, (i0, j0))


@dataclass
class Decision:
    """One decision of the explorer."""

    state: str  # "waiting" (no map or pose yet, or none since the last goal ended), "stale", "exploring", "done",
    # "blocked"
    reason: str = ""
    goal: tuple[float, float] | None = None  # the point to go to in the map frame (new or held)
    goal_changed: bool = False
    share: bool = False  # the policy chose comm: publish the map now
    candidates: list[tuple[float, float]] = field(default_factory=list)
    seconds: float = 0.0  # the decision's own time


@dataclass
class Mate:
    position: tuple[float, float]
    heard_at: float


class GoalExplorer:
    """Agent `agent_id` of a team exploring with a frontier model, on the maps and poses it is given."""

    def __init__(self, policy: FrontierPolicy, agent_id: int, map_timeout: float = 30.0, pose_timeout: float = 2.0,
                 mate_timeout: float = 2.0, rule: str | None = None, progress_timeout: float = 30.0,
                 share_in_range: bool = False):
        if rule is not None:
            if rule not in GOAL_RULES:
                raise ValueError(f"unknown goal rule {rule!r}; known: {GOAL_RULES}")
            # a rule chooses on the plain candidates (none of the model's own rules), greedy
            policy = FrontierPolicy(policy.actor, policy.cfg, name=rule, mode="greedy", allow_comm=False)
        self.policy, self.k, self.rule = policy, agent_id, rule
        self.share_in_range = share_in_range or rule is not None  # a rule always shares with a teammate in range
        self.cell = policy.cfg.cell_size
        self.rng = policy.agent_rng(0, agent_id)
        self.map_timeout, self.pose_timeout, self.mate_timeout = map_timeout, pose_timeout, mate_timeout
        self.own: CellMap | None = None
        self.own_image: MapImage | None = None
        self.shared: dict[int, CellMap] = {}  # teammate -> the last map it shared
        self.mates: dict[int, Mate] = {}
        self.pose: tuple[float, float] | None = None
        self.map_at = self.pose_at = -math.inf
        self.corner: tuple[int, int] | None = None  # lattice index of the canvas' cell [0, 0]
        self.shape = (0, 0)
        self.memory: FrontierMemory | None = None
        self.goal_cell: tuple[int, int] | None = None  # lattice index of the goal
        self.goal: tuple[float, float] | None = None
        self.counts = {"decisions": 0, "goals": 0, "shares": 0, "maps": 0, "shared_maps_merged": 0,
                       "goals_reached": 0, "goals_given_up": 0}
        # a goal ends when the robot is within a cell of it, or (explore_lite's rule, on the robot's own progress)
        # when it has not moved 0.1 m for progress_timeout while holding it (nav2 found no way there). Either way
        # the unknown cells around the goal's cell count as walls from then on: what a robot that got there could
        # not see (inside a wall, behind a corner) is no frontier, and two goals that take turns cannot hold it
        self.progress_timeout = progress_timeout
        self.given_up: set[tuple[int, int]] = set()
        self.moved = ((math.nan, math.nan), -math.inf)  # (where the robot last moved 0.1 m from, when)
        # when the last goal ended: "done" needs a map received after it, since a map that left the robot's
        # arrival out (SLAM lags the pose) shows no frontier near the goal whose unknown cells now count as walls
        self.goal_ended_at = -math.inf

    # ------------------------------------------------------------------ inputs

    def set_map(self, image: MapImage, now: float) -> None:
        self.own, self.own_image, self.map_at = cells_of_image(image, self.cell), image, now
        self.counts["maps"] += 1

    def set_pose(self, x: float, y: float, now: float) -> None:
        if not (math.isfinite(x) and math.isfinite(y)):
            raise MapError(f"a pose must be finite, got ({x}, {y})")
        self.pose, self.pose_at = (x, y), now

    def hear_mate(self, j: int, x: float, y: float, now: float) -> None:
        if math.isfinite(x) and math.isfinite(y):
            self.mates[j] = Mate((x, y), now)

    def add_shared(self, j: int, shared: CellMap) -> None:
        self.shared[j] = shared
        self.counts["shared_maps_merged"] += 1

    def shareable(self) -> CellMap | None:
        """What this robot shares when it chooses comm: its global map (own and teammates' maps merged)."""
        if self.corner is None:
            return None
        return CellMap(self._merged(), self.corner)

    # ------------------------------------------------------------------ the canvas

    def _fit_canvas(self) -> None:
        maps = [self.own, *self.shared.values()]
        lo = (min(m.corner[0] for m in maps if m), min(m.corner[1] for m in maps if m))
        hi = (max(m.end[0] for m in maps if m), max(m.end[1] for m in maps if m))
        if self.corner is not None:
            lo = (min(lo[0], self.corner[0]), min(lo[1], self.corner[1]))
            hi = (max(hi[0], self.corner[0] + self.shape[0]), max(hi[1], self.corner[1] + self.shape[1]))
        shape = (hi[0] - lo[0], hi[1] - lo[1])
        if shape[0] * shape[1] > MAX_MAP_CELLS:
            raise MapError(f"the team's maps span {shape[1]} x {shape[0]} cells, more than {MAX_MAP_CELLS}")
        if self.memory is None:
            self.memory = self.policy.agent_memory(*shape)
            self.memory.assign_headings(np.array([self.k]), self.policy.team_size)  # the heading convention's
        elif (lo, shape) != (self.corner, self.shape):
            assert self.corner is not None
            self.memory.move_canvas(self.corner[0] - lo[0], self.corner[1] - lo[1], *shape)
        self.corner, self.shape = lo, shape

    def _merged(self) -> np.ndarray:
        assert self.corner is not None
        merged = np.full(self.shape, UNKNOWN, dtype=np.int8)
        for m in (self.own, *self.shared.values()):
            if m is None:
                continue
            y, x = m.corner[0] - self.corner[0], m.corner[1] - self.corner[1]
            view = merged[y : y + m.cells.shape[0], x : x + m.cells.shape[1]]
            np.minimum(view, m.cells, out=view)  # Eq. 1: a cell known to any map is known
        return merged

    def _cell_of(self, x: float, y: float) -> tuple[int, int]:
        """The canvas cell [y, x] of a point of the map frame (may lie outside the canvas)."""
        assert self.corner is not None
        return math.floor(y / self.cell) - self.corner[0], math.floor(x / self.cell) - self.corner[1]

    def _point_of(self, cell: tuple[int, int]) -> tuple[float, float]:
        """The goal point of a canvas cell: the free pixel of the robot's own map nearest the cell's centre, or
        the centre where its own map holds none (a cell known from a teammate's map)."""
        assert self.corner is not None
        I, J = cell[0] + self.corner[0], cell[1] + self.corner[1]
        cx, cy = (J + 0.5) * self.cell, (I + 0.5) * self.cell
        image = self.own_image
        if image is None:
            return cx, cy
        r, (ox, oy) = image.resolution, image.origin
        h, w = image.values.shape
        y0, y1 = max(0, math.floor((I * self.cell - oy) / r)), min(h, math.ceil(((I + 1) * self.cell - oy) / r))
        x0, x1 = max(0, math.floor((J * self.cell - ox) / r)), min(w, math.ceil(((J + 1) * self.cell - ox) / r))
        if y0 >= y1 or x0 >= x1:
            return cx, cy
        block = image.values[y0:y1, x0:x1]
        ys, xs = np.nonzero((block >= 0) & (block < FREE_BELOW))
        if ys.size == 0:
            return cx, cy
        px, py = ox + (x0 + xs + 0.5) * r, oy + (y0 + ys + 0.5) * r
        best = int(np.argmin((px - cx) ** 2 + (py - cy) ** 2))
        return float(px[best]), float(py[best])

    # ------------------------------------------------------------------ deciding

    def decide(self, now: float) -> Decision:
        started = time.perf_counter()
        decision = self._decide(now)
        decision.seconds = time.perf_counter() - started
        return decision

    def _decide(self, now: float) -> Decision:
        if self.own is None or self.pose is None:
            missing = [name for name, have in (("map", self.own), ("pose", self.pose)) if have is None]
            return Decision("waiting", f"no {' and no '.join(missing)} yet", self.goal)
        stale = [f"{name} is {now - at:.1f} s old (limit {limit:g} s)"
                 for name, at, limit in (("map", self.map_at, self.map_timeout), ("pose", self.pose_at,
                                                                                  self.pose_timeout))
                 if limit > 0 and now - at > limit]
        if stale:
            return Decision("stale", "; ".join(stale) + ": the goal is held", self.goal)
        self._fit_canvas()
        assert self.memory is not None and self.corner is not None
        self._check_progress(now)
        known = self._merged()
        for I, J in self.given_up:
            y, x = I - self.corner[0], J - self.corner[1]
            around = known[max(0, y - 1) : y + 2, max(0, x - 1) : x + 2]
            around[around == UNKNOWN] = OCCUPIED
        y, x = self._cell_of(*self.pose)
        position = self._free_cell_near(known, y, x)
        if position is None:
            return Decision("blocked", f"the robot at cell [{y}, {x}] is not on known free space", self.goal)
        trans = np.full(self.shape, NO_AGENT, dtype=np.int8)
        trans[position] = AGENT_IN_RANGE
        for mate in self.mates.values():
            if now - mate.heard_at <= self.mate_timeout:
                my, mx = self._cell_of(*mate.position)
                if 0 <= my < self.shape[0] and 0 <= mx < self.shape[1] and known[my, mx] == FREE:
                    trans[my, mx] = AGENT_IN_RANGE
        here = np.array(position)
        mask = action_mask(known, trans, here)
        u = self.rng.random(2)
        draws = Draws(None if self.policy.mode == "greedy" else u[:1], u[1:])
        view = FrontierView(known[None], trans[None], here[None], mask[None])
        if self.rule is None:
            made = act_frontier(self.policy.actor, self.memory, view, draws, self.policy.cfg.comm_cells,
                                self.policy.allow_comm)
        else:
            options = frontier_options(self.policy.actor, self.memory, view, draws, self.policy.cfg.comm_cells,
                                       allow_comm=False)
            # a rule keeps its goal while that is still a frontier (reached or stuck ends it, `_check_progress`):
            # choosing again at every decision sends a robot back and forth between two frontiers
            keep = self.goal_cell is not None and self._is_frontier(known, self.goal_cell)
            choice = STAY_CHOICE if keep else rule_choice(self.rule, options.candidates)
            made = carry_out(options, np.array([choice]), self.memory, view, draws)
        self.counts["decisions"] += 1
        cand = made.candidates
        valid = cand.valid[0].numpy()
        cells = cand.cells[0].numpy()
        points = [self._point_of((int(cy), int(cx))) for (cy, cx), ok in zip(cells, valid) if ok]
        if not valid.any():
            self.goal_cell = self.goal = None
            if self.map_timeout > 0 and self.map_at <= self.goal_ended_at:  # 0: a map published once
                return Decision("waiting", "no frontier left in a map from before the last goal ended: waiting "
                                "for a newer map", None, candidates=points)
            return Decision("done", "no frontier left that the robot can reach", None, candidates=points)
        choice = int(made.choices[0])
        # the policy chooses when to share; with share_in_range (a rule: always) the map also goes out whenever a
        # teammate is in range, as a map-merging node would send it
        share = (choice == COMM_CHOICE and self.rule is None) or (self.share_in_range and self._mate_in_range(now))
        if share:
            self.counts["shares"] += 1
        target: tuple[int, int] | None = None
        if choice == HOLD_CHOICE or (choice < MAX_CANDIDATES and self.memory.rules.hold_steps > 0):
            held = self.memory.target[0]
            target = (int(held[0]), int(held[1])) if held[0] >= 0 else None
        elif choice < MAX_CANDIDATES:
            target = (int(cells[choice, 0]), int(cells[choice, 1]))
        changed = False
        if target is not None:
            lattice = (target[0] + self.corner[0], target[1] + self.corner[1])
            if lattice != self.goal_cell:
                self.goal_cell, self.goal, changed = lattice, self._point_of(target), True
                self.counts["goals"] += 1
        return Decision("exploring", "", self.goal, changed, share, points)

    def _is_frontier(self, known: np.ndarray, cell: tuple[int, int]) -> bool:
        """The lattice cell is known free with an unknown 8-neighbour on the canvas."""
        assert self.corner is not None
        y, x = cell[0] - self.corner[0], cell[1] - self.corner[1]
        if not (0 <= y < self.shape[0] and 0 <= x < self.shape[1]) or known[y, x] != FREE:
            return False
        return bool((known[max(0, y - 1) : y + 2, max(0, x - 1) : x + 2] == UNKNOWN).any())

    def _mate_in_range(self, now: float) -> bool:
        return any(now - mate.heard_at <= self.mate_timeout for mate in self.mates.values())

    def _check_progress(self, now: float) -> None:
        if self.pose is None:
            return
        anchor, since = self.moved
        stuck = False
        if not math.dist(self.pose, anchor) <= 0.1:  # moved (or the first pose: nan)
            self.moved = (self.pose, now)
        elif self.goal_cell is not None and 0 < self.progress_timeout < now - since:
            stuck = True
        if self.goal is None or self.goal_cell is None:
            return
        arrived = math.dist(self.pose, self.goal) <= self.cell
        if arrived or stuck:
            self.given_up.add(self.goal_cell)
            self.goal_ended_at = now
            self.counts["goals_reached" if arrived else "goals_given_up"] += 1
            self.goal_cell = self.goal = None
            self.moved = (self.pose, now)
            assert self.memory is not None
            self.memory.target[:] = -1

    def _free_cell_near(self, known: np.ndarray, y: int, x: int) -> tuple[int, int] | None:
        h, w = known.shape
        best = None
        for r in range(NEAR_FREE_CELLS + 1):
            for dy in range(-r, r + 1):
                for dx in range(-r, r + 1):
                    yy, xx = y + dy, x + dx
                    if max(abs(dy), abs(dx)) == r and 0 <= yy < h and 0 <= xx < w and known[yy, xx] == FREE:
                        d = dy * dy + dx * dx
                        if best is None or d < best[0]:
                            best = (d, (yy, xx))
            if best is not None:
                return best[1]
        return None
