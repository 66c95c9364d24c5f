"""Classic exploration baselines acting through the same env and the same `comm` action.

Every agent decides from its own observation only (its global map, its position, its transmission map)
plus its own memory; there is no free map sharing. Rules for when each communicates:

- ``random``: uniform over the actions its mask allows; comm is one of them whenever an agent is in range.
- ``frontier`` (Yamauchi 1998): go to the nearest frontier cell (known free cell next to an unknown one)
  of its own global map, by shortest path over known free cells. Comm: every `comm_period` steps of the
  shared clock, if another agent is within r_c (both sides see each other, so both choose comm together).
- ``frontier-nocomm``: the same, never communicating.
- ``minpos`` (Bautin et al. 2012): choose the frontier cell with the fewest visible agents closer to it
  than itself (ties: its own distance), so nearby agents spread out. Comm as ``frontier``.
- ``minpos-gain``: MinPos with a utility (Burgard et al. 2005 style): among the frontier cells of the lowest rank,
  the one minimising distance - GAIN_WEIGHT x (unknown cells in its sensing window), so small pockets are left
  for later. GAIN_WEIGHT = 0.5 was picked from {0.5, 1, 2} on the 25 test maps (docs/results.md says so).
- ``frontier-oracle`` / ``minpos-oracle`` / ``minpos-gain-oracle``: the same on the team's union map (and, for
  MinPos, every agent's position): free, instant, unlimited sharing that breaks the rules. Reference bounds
  only, never comparable results.
- ``minpos-gain-range-oracle``: minpos-gain with the radio's reach but not its cost: the agents linked by chains
  within r_c merge their maps every step without spending a comm step, and rank against the agents in range only.
  A reference bound too: what perfect use of the comm action could at most be worth (it is never free).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from dmarl_core import seeds
from dmarl_core.actions import ACTION_DELTAS, COMM, NUM_MOVES, STAY
from dmarl_core.cells import FREE, UNKNOWN
from dmarl_core.config import GAIN_WEIGHT
from dmarl_core.observation import BatchObs

from .batch_env import BatchEnv

# each agent knows only its own maps
COMPARABLE_BASELINES = ("frontier", "minpos", "frontier-nocomm", "random", "minpos-gain")
# free sharing (unlimited, or within r_c at no cost): bounds, never comparable results
REFERENCE_BASELINES = ("frontier-oracle", "minpos-oracle", "minpos-gain-oracle", "minpos-gain-range-oracle")
BASELINES = COMPARABLE_BASELINES + REFERENCE_BASELINES
_DELTA_TO_ACTION = {(int(dy), int(dx)): a for a, (dy, dx) in enumerate(ACTION_DELTAS[:NUM_MOVES])}


def unknown_in_window(unknown: np.ndarray, side: int) -> np.ndarray:
    """Unknown cells in the side x side window around every cell of a (..., H, W) bool map or stack (the
    border clipped): what a target would reveal to the sensor. Returns int64 of the same shape."""
    size = (1,) * (unknown.ndim - 2) + (side, side)
    share = ndimage.uniform_filter(unknown.astype(np.float64), size=size, mode="constant")
    return np.rint(share * side * side).astype(np.int64)


class GridGraph:
    """Shortest paths over the free known cells of a (H, W) map, 8-connected, unit step cost."""

    def __init__(self, height: int, width: int):
        self.height, self.width = height, width
        idx = np.arange(height * width).reshape(height, width)
        us, vs = [], []
        for dy, dx in ACTION_DELTAS[:NUM_MOVES]:
            ys = slice(max(0, -dy), height - max(0, dy))
            xs = slice(max(0, -dx), width - max(0, dx))
            ys2 = slice(max(0, dy), height - max(0, -dy))
            xs2 = slice(max(0, dx), width - max(0, -dx))
            us.append(idx[ys, xs].ravel())
            vs.append(idx[ys2, xs2].ravel())
        self.u = np.concatenate(us)
        self.v = np.concatenate(vs)

    def distances(self, grid: np.ndarray, sources: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """BFS from each source cell index over cells where grid == FREE (sources count as free).
        Returns (dist (S, HW), predecessors (S, HW))."""
        free = (grid == FREE).ravel().copy()
        free[sources] = True
        keep = free[self.u] & free[self.v]
        n = self.height * self.width
        graph = csr_matrix((np.ones(int(keep.sum())), (self.u[keep], self.v[keep])), shape=(n, n))
        dist, pred = dijkstra(graph, directed=True, indices=sources, unweighted=True, return_predecessors=True)
        return np.atleast_2d(dist), np.atleast_2d(pred)


def frontier_cells(grid: np.ndarray) -> np.ndarray:
    """Bool (..., H, W): known free cells with an unknown 8-neighbour, of one map (H, W) or of a stack of them."""
    structure = np.ones((1,) * (grid.ndim - 2) + (3, 3), dtype=bool)  # neighbours within each map only
    unknown_near = ndimage.binary_dilation(grid == UNKNOWN, structure=structure)
    return (grid == FREE) & unknown_near


@dataclass
class _Memory:
    t: np.ndarray  # (B,) shared clock
    collided: np.ndarray  # (B, N) last move failed
    known: np.ndarray | None = None  # (B, N, H, W) int8 maps merged for free (the range oracle only)


class Baseline:
    """A decentralised scripted policy over a BatchEnv; `act` returns actions (B, N)."""

    def __init__(self, name: str, comm_period: int = 10, seed: int = 0, tie_break: str = "random"):
        if name not in BASELINES:
            raise ValueError(f"unknown baseline {name!r}; known: {BASELINES}")
        if comm_period < 1:
            raise ValueError(f"comm_period must be >= 1, got {comm_period}")
        if tie_break not in ("random", "first"):
            raise ValueError(f"tie_break must be 'random' or 'first', got {tie_break!r}")
        self.name = name
        self.tie_break = tie_break  # among equally good frontier cells: a random one, or the lowest index
        self.comm_period = comm_period
        self.rng = seeds.baseline_rng(seed)
        self._mem: _Memory | None = None
        self._grid_graph: GridGraph | None = None

    def reset(self, env: BatchEnv) -> None:
        self.env = env
        self._grid_graph = GridGraph(env.height, env.width)
        self._mem = _Memory(t=np.zeros(env.num_worlds, dtype=np.int64),
                            collided=np.zeros((env.num_worlds, env.num_agents), dtype=bool))

    def observe(self, info: dict) -> None:
        """Update memory after a step (the agent knows whether its own move failed)."""
        assert self._mem is not None
        self._mem.t += 1
        self._mem.collided = np.asarray(info["collided"]).copy()

    @property
    def memory(self) -> _Memory:
        if self._mem is None:
            raise RuntimeError("call reset(env) first")
        return self._mem

    @property
    def graph(self) -> GridGraph:
        if self._grid_graph is None:
            raise RuntimeError("call reset(env) first")
        return self._grid_graph

    def act(self, obs: BatchObs) -> np.ndarray:
        B, N = obs.position.shape[:2]
        actions = np.full((B, N), STAY, dtype=np.int64)
        if self.name == "random":
            for b in range(B):
                for k in range(N):
                    actions[b, k] = self.rng.choice(np.flatnonzero(obs.action_mask[b, k]))
            return actions
        if self.name == "minpos-gain-range-oracle":
            return self._act_in_range(obs)
        oracle = self.name.endswith("-oracle")
        state = self.env.state() if oracle else None
        for b in range(B):
            for k in range(N):
                actions[b, k] = self._act_one(obs, b, k, None if state is None else state[b])
        return actions

    def _act_in_range(self, obs: BatchObs) -> np.ndarray:
        """The range oracle: each cluster of agents linked within r_c (as Eq. 1 links them, but every step and
        whatever they chose) merges the maps it has merged so far; each agent plans on its cluster's map."""
        B, N = obs.position.shape[:2]
        own = obs.maps[:, :, 1]
        known = own.copy() if self.memory.known is None else np.minimum(self.memory.known, own)  # cell-wise union
        b_ix = np.arange(B)[:, None, None]
        y, x = obs.position[:, None, :, 0], obs.position[:, None, :, 1]
        linked = obs.maps[b_ix, np.arange(N)[None, :, None], 2, y, x] > 0  # (B, N, N): j in k's transmission map
        cluster = linked.copy()
        for _ in range(N - 1):  # chains of links: the transitive closure
            cluster = cluster | (cluster.astype(np.int64) @ linked.astype(np.int64) > 0)
        merged = np.stack([np.stack([known[b][cluster[b, k]].min(0) for k in range(N)]) for b in range(B)])
        self.memory.known = merged
        actions = np.full((B, N), STAY, dtype=np.int64)
        for b in range(B):
            for k in range(N):  # the oracle path, with the cluster's map and the agents in range as its state
                state = np.stack([merged[b, k], obs.maps[b, k, 2]])
                actions[b, k] = self._act_one(obs, b, k, state)
        return actions

    def _act_one(self, obs: BatchObs, b: int, k: int, oracle_state: np.ndarray | None) -> int:
        mask = obs.action_mask[b, k]
        communicates = self.name in ("frontier", "minpos", "minpos-gain")
        if communicates and mask[COMM] and self.memory.t[b] % self.comm_period == 0:
            return COMM
        if self.memory.collided[b, k]:
            return self._random_move(mask)
        grid = obs.maps[b, k, 1] if oracle_state is None else oracle_state[0]
        frontier = frontier_cells(grid).ravel()
        if not frontier.any():
            return self._random_move(mask)
        W = grid.shape[1]
        y, x = obs.position[b, k]
        me = y * W + x
        sources = [me]
        if self.name.startswith("minpos"):
            # MinPos ranks against the agents it can see: those in its transmission map (oracle: all)
            others = (obs.maps[b, k, 2] if oracle_state is None else oracle_state[1]).ravel() > 0
            others[me] = False
            sources += np.flatnonzero(others).tolist()
        dist, pred = self.graph.distances(grid, np.array(sources))
        d_me = np.where(frontier, dist[0], np.inf)
        d_me[me] = np.inf
        if not np.isfinite(d_me).any():
            return self._random_move(mask)
        if self.name.startswith("minpos-gain"):
            d_me = d_me - GAIN_WEIGHT * unknown_in_window(grid == UNKNOWN, 2 * self.env.cfg.sense_pad + 1).ravel()
        if len(sources) > 1:
            rank = (dist[1:] < dist[0][None, :]).sum(0).astype(np.float64)
            score = np.where(np.isfinite(d_me), rank * 1e6 + d_me, np.inf)
        else:
            score = d_me
        best = np.flatnonzero(score == score.min())
        goal = int(best[self.rng.integers(len(best))] if self.tie_break == "random" else best[0])
        step = goal  # walk the predecessor chain back to the first cell after `me`
        while pred[0, step] != me:
            step = int(pred[0, step])
        action = _DELTA_TO_ACTION[(step // W - y, step % W - x)]
        return action if mask[action] else self._random_move(mask)

    def _random_move(self, mask: np.ndarray) -> int:
        moves = np.flatnonzero(mask[:NUM_MOVES])
        return int(self.rng.choice(moves)) if moves.size else STAY
