"""The per-cell work of the frontier candidates, compiled (numba): one pass per agent row instead of one numpy
pass over the whole (M, H, W) stack per BFS level.

`scan_candidates` does, for each row, what `frontier.candidates` needs cell by cell: the BFS from the agent over
its known free cells, the reachable frontier cells, the nearest frontier cell of every BLOCK x BLOCK tile and the
nearest tiles, the `minpos-gain` rule's pick over every frontier cell, and the counts the features read at each
candidate (unknown cells in the sensing window and a wider one; the latest teammate sighting within r_c).
`advance_ghosts` moves the teammates an agent remembers but no longer sees (`FrontierMemory`'s ghosts).
`steps_toward` gives the planner what it reads around an agent: a BFS from its target, as far as the agent, and
the unknown cells each neighbouring move would show. Every tie is broken as the numpy version of docs/training.md
broke it (lowest cell index), so the shipped models act exactly as before (`scripts/check_shipped_evals.py`).
The first call compiles (a few seconds); the machine code is cached beside this file (numba's `cache=True`).
"""

from __future__ import annotations

import numba
import numpy as np

_NEIGHBOURS = np.array([(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dy or dx], dtype=np.int64)


@numba.njit(cache=True)
def _bfs(walk, sy, sx, limit, dist, queue):
    """Unit-cost 8-connected BFS over `walk` (H, W) bool from the cells (sy[i], sx[i]) into `dist` (H, W) float32
    (inf where unreached); cells at distance `limit` are not expanded. `queue`: scratch of H * W int64."""
    H, W = walk.shape
    dist[:, :] = np.inf
    head, tail = 0, 0
    for i in range(len(sy)):
        if dist[sy[i], sx[i]] != 0:
            dist[sy[i], sx[i]] = 0
            queue[tail] = sy[i] * W + sx[i]
            tail += 1
    while head < tail:
        c = queue[head]
        head += 1
        y, x = c // W, c % W
        d = dist[y, x]
        if d >= limit:
            continue
        for n in range(8):
            ny, nx = y + _NEIGHBOURS[n, 0], x + _NEIGHBOURS[n, 1]
            if 0 <= ny < H and 0 <= nx < W and walk[ny, nx] and dist[ny, nx] == np.inf:
                dist[ny, nx] = d + 1
                queue[tail] = ny * W + nx
                tail += 1


@numba.njit(cache=True)
def _integral(mask, out):
    """Summed-area table of a (H, W) bool mask into out (H + 1, W + 1) int64."""
    H, W = mask.shape
    out[0, :] = 0
    for y in range(H):
        out[y + 1, 0] = 0
        run = 0
        for x in range(W):
            run += mask[y, x]
            out[y + 1, x + 1] = out[y, x + 1] + run


@numba.njit(cache=True)
def _box(integral, y, x, radius):
    """True cells of the mask in the (2r+1)^2 square around (y, x), clipped at the border."""
    H, W = integral.shape[0] - 1, integral.shape[1] - 1
    y0, y1 = max(y - radius, 0), min(y + radius + 1, H)
    x0, x1 = max(x - radius, 0), min(x + radius + 1, W)
    return integral[y1, x1] - integral[y0, x1] - integral[y1, x0] + integral[y0, x0]


@numba.njit(cache=True)
def wavefront(passable, sources):
    """BFS distances (8-connected, unit cost) over `passable` cells from `sources`, for every map of a stack.
    passable, sources: (M, H, W) bool (sources count as passable). Returns (M, H, W) float32, inf unreachable."""
    M, H, W = passable.shape
    dist = np.empty((M, H, W), dtype=np.float32)
    queue = np.empty(H * W, dtype=np.int64)
    for m in range(M):
        sy, sx = np.nonzero(sources[m])
        _bfs(passable[m] | sources[m], sy.astype(np.int64), sx.astype(np.int64), np.inf, dist[m], queue)
    return dist


@numba.njit(cache=True)
def scan_candidates(free, unknown, position, mates, mates_valid, sighted, block, tile_count, slots, sense_radius,
                    wide_radius, sight_radius, gain_weight, tie_uniforms, heading, heading_cost):
    """Per row m of (M, H, W) `free`/`unknown` with the agent at position[m] and teammates mates[m][mates_valid[m]]:
    dist (M, H, W) float32, BFS from the agent over free cells;
    cells (M, slots, 2): the frontier cells of the `tile_count` nearest tiles (nearest first, ties: lower tile
      index; a tile's cell is its nearest reachable frontier cell, ties: lowest index in the tile), then in the
      last slot the `minpos-gain` pick (ties: the lowest index where tie_uniforms[m] < 0, else the one at that
      share of the tied cells in row-major order; where heading_cost > 0 its utility adds heading_cost x (1 -
      cos of the cell's bearing from heading[m], a unit [y, x]) / 2, the heading convention); (0, 0) where a slot
      has none;
    cand_d (M, slots): BFS distance of each cell, H * W + 1 where a slot has none;
    near (M, slots), wide (M, slots): unknown cells within sense_radius and wide_radius of each cell (clipped);
    seen_at (M, slots): the latest step in `sighted` within sight_radius of each cell."""
    M, H, W = free.shape
    none = H * W + 1
    hb, wb = -(-H // block), -(-W // block)
    n_tiles, in_tile = hb * wb, block * block
    k = min(tile_count, n_tiles)
    util = slots - 1
    dist = np.empty((M, H, W), dtype=np.float32)
    cells = np.zeros((M, slots, 2), dtype=np.int64)
    cand_d = np.full((M, slots), none, dtype=np.int64)
    near = np.zeros((M, slots), dtype=np.int64)
    wide = np.zeros((M, slots), dtype=np.int64)
    seen_at = np.zeros((M, slots), dtype=np.int64)
    queue = np.empty(H * W, dtype=np.int64)
    integral = np.empty((H + 1, W + 1), dtype=np.int64)
    tile_key = np.empty(n_tiles, dtype=np.int64)
    walk = np.empty((H, W), dtype=np.bool_)
    here_y, here_x = np.empty(1, dtype=np.int64), np.empty(1, dtype=np.int64)
    keys = np.empty((H, W), dtype=np.float64)
    for m in range(M):
        py, px = position[m, 0], position[m, 1]
        walk[:, :] = free[m]
        walk[py, px] = True
        here_y[0], here_x[0] = py, px
        d = dist[m]
        _bfs(walk, here_y, here_x, np.inf, d, queue)
        _integral(unknown[m], integral)
        tile_key[:] = none * in_tile
        best_key, pick_y, pick_x = np.inf, -1, -1
        keys[:, :] = np.inf
        for y in range(H):
            for x in range(W):
                if not free[m, y, x] or d[y, x] == np.inf or (y == py and x == px):
                    continue
                if _box(integral, y, x, 1) == 0:  # no unknown 8-neighbour: not a frontier cell
                    continue
                di = np.int64(d[y, x])
                t = (y // block) * wb + x // block
                key = di * in_tile + (y % block) * block + x % block
                if key < tile_key[t]:
                    tile_key[t] = key
                closer = 0
                for p in range(mates.shape[1]):
                    if mates_valid[m, p] and max(abs(y - mates[m, p, 0]), abs(x - mates[m, p, 1])) < d[y, x]:
                        closer += 1
                utility = float(closer * 4 * H * W + di) - gain_weight * _box(integral, y, x, sense_radius)
                if heading_cost > 0:  # the heading convention: the bearing's turn from the row's heading
                    ry, rx = y - py, x - px
                    turn = 1.0 - (ry * heading[m, 0] + rx * heading[m, 1]) / np.sqrt(ry * ry + rx * rx)
                    utility += heading_cost * turn / 2
                keys[y, x] = utility
                if utility < best_key:
                    best_key, pick_y, pick_x = utility, y, x
        if pick_y >= 0 and tie_uniforms[m] >= 0:
            ties = 0
            for y in range(H):
                for x in range(W):
                    ties += keys[y, x] == best_key
            skip = min(int(tie_uniforms[m] * ties), ties - 1)
            for y in range(H):
                for x in range(W):
                    if keys[y, x] == best_key:
                        if skip == 0:
                            pick_y, pick_x = y, x
                        skip -= 1
        tile_d = tile_key // in_tile
        order = np.argsort(tile_d * n_tiles + np.arange(n_tiles))[:k]
        for s in range(k):
            t = order[s]
            inner = tile_key[t] % in_tile
            if tile_d[t] < none:
                cand_d[m, s] = tile_d[t]
                cells[m, s, 0] = (t // wb) * block + inner // block
                cells[m, s, 1] = (t % wb) * block + inner % block
        if pick_y >= 0:
            cand_d[m, util] = np.int64(d[pick_y, pick_x])
            cells[m, util, 0], cells[m, util, 1] = pick_y, pick_x
        for s in range(slots):
            y, x = cells[m, s, 0], cells[m, s, 1]
            near[m, s] = _box(integral, y, x, sense_radius)
            wide[m, s] = _box(integral, y, x, wide_radius)
            latest = sighted[m, y, x]
            for yy in range(max(y - sight_radius, 0), min(y + sight_radius + 1, H)):
                for xx in range(max(x - sight_radius, 0), min(x + sight_radius + 1, W)):
                    latest = max(latest, sighted[m, yy, xx])
            seen_at[m, s] = latest
    return dist, cells, cand_d, near, wide, seen_at


@numba.njit(cache=True)
def advance_ghosts(free, unknown, claimed_at, ghosts, t, claim_after, sense_radius, gain_weight):
    """One step of each row's ghosts: a teammate that left range, simulated on the agent's own map as the
    utility of the `minpos-gain` rule (without its rank) would move it, claiming the unknown cells of its sensing
    window as it goes.
    free, unknown: (M, H, W) bool, the agent's map; claimed_at: (M, H, W) int64, the step a ghost claimed a cell
    (claims made at or after step claim_after[m] count), updated in place; t: (M,) each row's step;
    ghosts: (M, G, 3) int64 [y, x, born], born < 0 for an empty slot, moved in place.
    A ghost walks known free and claimed cells (unknown ones, taken as free: it stands for a teammate that sees
    them) to the cell of that walk next to an unclaimed unknown cell with the least BFS distance - gain_weight x
    unclaimed unknown cells within sense_radius (ties: lowest index), one step a call, then claims its window at
    step t[m]. Ghosts of one row move in slot order, each after the claims of the last."""
    M, H, W = free.shape
    dist = np.empty((H, W), dtype=np.float32)
    queue = np.empty(H * W, dtype=np.int64)
    integral = np.empty((H + 1, W + 1), dtype=np.int64)
    walk = np.empty((H, W), dtype=np.bool_)
    unseen = np.empty((H, W), dtype=np.bool_)
    gy, gx = np.empty(1, dtype=np.int64), np.empty(1, dtype=np.int64)
    for m in range(M):
        for g in range(ghosts.shape[1]):
            if ghosts[m, g, 2] < 0:
                continue
            for y in range(H):
                for x in range(W):
                    claimed = claimed_at[m, y, x] >= claim_after[m]
                    walk[y, x] = free[m, y, x] or (unknown[m, y, x] and claimed)
                    unseen[y, x] = unknown[m, y, x] and not claimed
            gy[0], gx[0] = ghosts[m, g, 0], ghosts[m, g, 1]
            walk[gy[0], gx[0]] = True
            _bfs(walk, gy, gx, np.inf, dist, queue)
            _integral(unseen, integral)
            best, ty, tx = np.inf, -1, -1
            for y in range(H):
                for x in range(W):
                    if dist[y, x] == np.inf or dist[y, x] == 0 or _box(integral, y, x, 1) == 0:
                        continue
                    key = dist[y, x] - gain_weight * _box(integral, y, x, sense_radius)
                    if key < best:
                        best, ty, tx = key, y, x
            if ty < 0:
                continue
            while dist[ty, tx] > 1:  # back along the BFS to the first step from the ghost
                for n in range(8):
                    ny, nx = ty + _NEIGHBOURS[n, 0], tx + _NEIGHBOURS[n, 1]
                    if 0 <= ny < H and 0 <= nx < W and dist[ny, nx] == dist[ty, tx] - 1:
                        ty, tx = ny, nx
                        break
            ghosts[m, g, 0], ghosts[m, g, 1] = ty, tx
            for y in range(max(ty - sense_radius, 0), min(ty + sense_radius + 1, H)):
                for x in range(max(tx - sense_radius, 0), min(tx + sense_radius + 1, W)):
                    if unknown[m, y, x] and claimed_at[m, y, x] < claim_after[m]:
                        claimed_at[m, y, x] = t[m]


@numba.njit(cache=True)
def steps_toward(free, unknown, position, target, target_dist, deltas, radius):
    """What the planner reads around each agent row m: for each move deltas[j] (8, 2) from position[m], the BFS
    distance of that neighbour from target[m] over free cells and the agent's own (inf outside the map or beyond
    target_dist[m]), and the unknown cells within `radius` of it (clipped; 0 outside the map).
    free, unknown: (M, H, W) bool. Returns (M, 8) float32 and (M, 8) int64."""
    M, H, W = free.shape
    J = len(deltas)
    to_target = np.full((M, J), np.inf, dtype=np.float32)
    gain = np.zeros((M, J), dtype=np.int64)
    dist = np.empty((H, W), dtype=np.float32)
    queue = np.empty(H * W, dtype=np.int64)
    integral = np.empty((H + 1, W + 1), dtype=np.int64)
    walk = np.empty((H, W), dtype=np.bool_)
    ty, tx = np.empty(1, dtype=np.int64), np.empty(1, dtype=np.int64)
    for m in range(M):
        py, px = position[m, 0], position[m, 1]
        walk[:, :] = free[m]
        walk[py, px] = True
        ty[0], tx[0] = target[m, 0], target[m, 1]
        _bfs(walk, ty, tx, target_dist[m], dist, queue)
        _integral(unknown[m], integral)
        for j in range(J):
            ny, nx = py + deltas[j, 0], px + deltas[j, 1]
            if 0 <= ny < H and 0 <= nx < W:
                to_target[m, j] = dist[ny, nx]
                gain[m, j] = _box(integral, ny, nx, radius)
    return to_target, gain


@numba.njit(cache=True)
def teammate_cells(trans, position, mark):
    """The cells marked `mark` in each row of (M, H, W) `trans` other than the agent's own, row-major:
    (M, P, 2) int64 padded with 0 and (M, P) bool valid, P = max(1, most marks in a row)."""
    M, H, W = trans.shape
    counts = np.zeros(M, dtype=np.int64)
    for m in range(M):
        for y in range(H):
            for x in range(W):
                if trans[m, y, x] == mark and not (y == position[m, 0] and x == position[m, 1]):
                    counts[m] += 1
    P = max(1, counts.max()) if M else 1
    cells = np.zeros((M, P, 2), dtype=np.int64)
    valid = np.zeros((M, P), dtype=np.bool_)
    for m in range(M):
        n = 0
        for y in range(H):
            for x in range(W):
                if trans[m, y, x] == mark and not (y == position[m, 0] and x == position[m, 1]):
                    cells[m, n, 0], cells[m, n, 1] = y, x
                    valid[m, n] = True
                    n += 1
    return cells, valid


KERNELS = ("wavefront", "teammate_cells", "scan_candidates", "advance_ghosts", "steps_toward")


def compile_kernels() -> bool:
    """Compile every kernel for the argument types the project passes, or load the machine code numba cached
    beside this file (the set-up and the colcon install call this once, so no run pays the compilation). True
    when every kernel came from the cache."""
    free = np.ones((1, 6, 6), dtype=np.bool_)
    unknown = np.zeros((1, 6, 6), dtype=np.bool_)
    here = np.array([[2, 2]], dtype=np.int64)
    wavefront(free, unknown)
    teammate_cells(np.zeros((1, 6, 6), dtype=np.int8), here, 1)
    scan_candidates(free, unknown, here, np.zeros((1, 1, 2), dtype=np.int64), np.zeros((1, 1), dtype=np.bool_),
                    np.zeros((1, 6, 6), dtype=np.int64), 5, 16, 17, 2, 7, 10, 0.5, np.zeros(1), np.zeros((1, 2)), 0.0)
    advance_ghosts(free, unknown, np.zeros((1, 6, 6), dtype=np.int64), np.array([[[1, 1, 0]]], dtype=np.int64),
                   np.ones(1, dtype=np.int64), np.zeros(1, dtype=np.int64), 2, 0.5)
    steps_toward(free, unknown, here, np.array([[4, 4]], dtype=np.int64), np.array([2.0], dtype=np.float32),
                 _NEIGHBOURS, 2)
    return all(sum(globals()[name].stats.cache_hits.values()) > 0 for name in KERNELS)


if __name__ == "__main__":
    compile_kernels()
