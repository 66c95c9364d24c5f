"""Vectorized world: B independent worlds advanced at once in numpy, observations written in place.

Semantics are exactly those of the PettingZoo env (`dmarl_sim.env`), which is the readable reference;
`tests/test_batch_equals_single.py` drives both with the same seeds and actions and compares every step.
No Python loop runs over cells or agents on the step path: every update is a gather/scatter on flat
indices into the observation buffer, which holds the world's maps themselves.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from dmarl_core import seeds
from dmarl_core.actions import ACTION_DELTAS, COMM, NUM_ACTIONS, NUM_MOVES, STAY, check_actions, window_offsets
from dmarl_core.cells import AGENT_IN_RANGE, FREE, NO_AGENT, OCCUPIED, UNKNOWN
from dmarl_core.config import EnvConfig
from dmarl_core.maps import check_map, check_starts, generate_map, sample_starts
from dmarl_core.observation import BatchObs

from .metrics import episode_record, jaccard_of_local_maps
from .rewards import StepCounts, near_boundary, step_rewards

LOCAL, GLOBAL, TRANS = 0, 1, 2


class BatchEnv:
    """B worlds of one config. `step` takes actions (B, N) and returns obs, rewards (B, N),
    terminated (B,), truncated (B,), info. With autoreset, a finished world is reset in the same
    step (its final metrics are in info["final"]) and drawn anew from its own generator."""

    def __init__(self, cfg: EnvConfig, num_worlds: int, autoreset: bool = True):
        if num_worlds < 1:
            raise ValueError(f"num_worlds must be >= 1, got {num_worlds}")
        self.cfg = cfg
        self.num_worlds = B = num_worlds
        self.num_agents = N = cfg.num_agents
        self.autoreset = autoreset
        self._shape(cfg.grid_size, cfg.grid_size)
        self.rngs = seeds.world_rngs(list(range(B)), B)  # until a reset names seeds
        self._window = window_offsets(cfg.sense_pad)  # (K, 2)
        self._eye = np.eye(N, dtype=bool)
        self._world_ix = np.arange(B)
        del B, N

    def _shape(self, height: int, width: int) -> None:
        B, N = self.num_worlds, self.num_agents
        self.height, self.width = H, W = height, width
        self.num_cells = H * W
        self.truth = np.zeros((B, H, W), dtype=np.int8)  # ground truth, 0 free / 1 occupied
        self.free_mask = np.zeros((B, H, W), dtype=bool)
        self.free_count = np.zeros(B, dtype=np.int64)
        self.maps = np.full((B, N, 3, H, W), UNKNOWN, dtype=np.int8)  # the observation buffer is the state
        self.pos = np.zeros((B, N, 2), dtype=np.int64)  # [y, x]
        self.action_mask = np.ones((B, N, NUM_ACTIONS), dtype=bool)
        self.team_known = np.zeros((B, H, W), dtype=bool)  # union of the local maps
        self.unknown_in_global = np.zeros((B, N), dtype=np.int64)
        self.since_comm = np.zeros((B, N, N), dtype=np.int64)  # o_{k,j}: k's discoveries since comm with j
        self.prev_gain = np.zeros((B, N), dtype=np.int64)
        self.within = np.zeros((B, N, N), dtype=bool)  # direct links (distance <= r_c)
        self.t = np.zeros(B, dtype=np.int64)
        self.ig = np.zeros(B, dtype=np.int64)
        self.collisions = np.zeros(B, dtype=np.int64)
        self.comm_events = np.zeros(B, dtype=np.int64)
        self.coverage = np.zeros(B, dtype=np.float64)
        self._flat = self.maps.reshape(-1)
        ab = (np.arange(B)[:, None] * N + np.arange(N)[None, :]) * 3 * self.num_cells  # (B, N)
        self._local_base = ab[:, :, None]
        self._global_base = ab[:, :, None] + self.num_cells
        self._trans_base = ab[:, :, None] + 2 * self.num_cells
        self._cell_base = (np.arange(B) * self.num_cells)[:, None, None]
        self._last_ti = np.broadcast_to(self._trans_base, (B, N, N)).copy()

    # ------------------------------------------------------------------ reset

    def obs(self) -> BatchObs:
        return BatchObs(self.maps, self.pos, self.action_mask)

    def reset(
        self,
        seed: int | Sequence[int] | None = None,
        maps: Sequence[np.ndarray] | None = None,
        starts: Sequence[np.ndarray] | None = None,
    ) -> BatchObs:
        """Reset every world. `seed`: one int (spawned per world) or one seed per world.
        `maps`/`starts`: fixed worlds (e.g. the test maps); all maps must share one shape."""
        B = self.num_worlds
        if isinstance(seed, Sequence):
            if len(seed) != B:
                raise ValueError(f"got {len(seed)} seeds for {B} worlds")
            self.rngs = seeds.world_rngs(list(seed), B)
        elif seed is not None:
            self.rngs = seeds.world_rngs(int(seed), B)
        if maps is not None:
            if len(maps) != B:
                raise ValueError(f"got {len(maps)} maps for {B} worlds")
            shapes = {np.asarray(m).shape for m in maps}
            if len(shapes) != 1:
                raise ValueError(f"all maps of a batch must share one shape, got {sorted(shapes)}")
            (shape,) = shapes
            if shape != (self.height, self.width):
                self._shape(*shape)
        for b in range(B):
            grid = None if maps is None else maps[b]
            start = None if starts is None else starts[b]
            self._reset_world(b, grid, start)
        self._refresh_links_and_masks()
        return self.obs()

    def _reset_world(self, b: int, grid: np.ndarray | None, starts: np.ndarray | None) -> None:
        cfg, rng = self.cfg, self.rngs[b]
        if grid is None:
            if (self.height, self.width) != (cfg.grid_size, cfg.grid_size):
                self._shape(cfg.grid_size, cfg.grid_size)
            grid = generate_map(rng, cfg.grid_size, cfg.obstacle_density, cfg.map_family)
        else:
            grid = check_map(grid)
        if starts is None:
            starts = sample_starts(rng, grid, self.num_agents, cfg.start_placement, cfg.comm_cells)
        else:
            starts = check_starts(grid, starts, self.num_agents)
        self.truth[b] = grid
        self.free_mask[b] = grid == FREE
        self.free_count[b] = int(self.free_mask[b].sum())
        self.maps[b] = UNKNOWN
        self.maps[b, :, TRANS] = 0
        self.pos[b] = starts
        self.team_known[b] = False
        self.since_comm[b] = 0
        self.prev_gain[b] = 0
        self.unknown_in_global[b] = self.num_cells
        self.t[b] = self.ig[b] = self.collisions[b] = self.comm_events[b] = 0
        rows = np.array([b])
        gain, _ = self._sense(rows)
        self.unknown_in_global[b] -= gain[0]
        self.coverage[b] = self._coverage(rows)[0]

    # ------------------------------------------------------------------ step pieces

    def _sense(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Write the sensed square into local and global maps of worlds `rows`.
        Returns (new cells in global, new cells in local), each (len(rows), N)."""
        H, W = self.height, self.width
        cells = self.pos[rows][:, :, None, :] + self._window  # (R, N, K, 2)
        valid = (cells[..., 0] >= 0) & (cells[..., 0] < H) & (cells[..., 1] >= 0) & (cells[..., 1] < W)
        # clipping maps an outside offset onto an edge cell that is inside the window anyway
        cell = np.clip(cells[..., 0], 0, H - 1) * W + np.clip(cells[..., 1], 0, W - 1)  # (R, N, K)
        truth = self.truth.reshape(-1)[self._cell_base[rows] + cell]
        li = self._local_base[rows] + cell
        gi = self._global_base[rows] + cell
        flat = self._flat
        new_local = valid & (flat[li] == UNKNOWN)
        new_global = valid & (flat[gi] == UNKNOWN)
        flat[li] = truth
        flat[gi] = truth
        self.team_known.reshape(-1)[self._cell_base[rows] + cell] = True
        return new_global.sum(-1), new_local.sum(-1)

    def _coverage(self, rows: np.ndarray) -> np.ndarray:
        known_free = (self.team_known[rows] & self.free_mask[rows]).reshape(len(rows), -1)
        return np.count_nonzero(known_free, axis=1) / self.free_count[rows]

    def _move(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Simultaneous moves; a move fails (collision) into an obstacle, off the map, onto a cell
        held by an agent at the start of the step, or onto a cell another agent also moves to."""
        H, W = self.height, self.width
        moving = actions < NUM_MOVES
        target = self.pos + ACTION_DELTAS[actions]  # (B, N, 2)
        inside = (target[..., 0] >= 0) & (target[..., 0] < H) & (target[..., 1] >= 0) & (target[..., 1] < W)
        cell = np.clip(target[..., 0], 0, H - 1) * W + np.clip(target[..., 1], 0, W - 1)
        free = self.truth.reshape(-1)[self._cell_base[:, :, 0] + cell] == FREE
        tgt_cell = np.where(moving & inside, cell, -1)  # off-map targets clip onto real cells: drop them
        pos_cell = self.pos[..., 0] * W + self.pos[..., 1]
        held = ((tgt_cell[:, :, None] == pos_cell[:, None, :]) & ~self._eye).any(-1)
        shared = ((tgt_cell[:, :, None] == tgt_cell[:, None, :]) & ~self._eye & moving[:, None, :]).any(-1)
        ok = moving & inside & free & ~held & ~shared
        np.copyto(self.pos, target, where=ok[..., None])
        return ok, moving & ~ok

    def _refresh_links_and_masks(self) -> None:
        """Direct links, transmission maps and action masks from the current positions."""
        B, _N, H, W = self.num_worlds, self.num_agents, self.height, self.width
        diff = self.pos[:, :, None, :] - self.pos[:, None, :, :]
        self.within = (diff**2).sum(-1) <= self.cfg.comm_cells**2  # (B, N, N), diagonal True
        pos_cell = self.pos[..., 0] * W + self.pos[..., 1]  # (B, N)
        ti = self._trans_base + pos_cell[:, None, :]  # (B, N, N): agent k's map, cell of agent j
        self._flat[self._last_ti] = NO_AGENT  # clear only the marks of the previous step
        self._flat[ti] = self.within
        self._last_ti = ti
        target = self.pos[:, :, None, :] + ACTION_DELTAS[None, None, :NUM_MOVES]  # (B, N, 8, 2)
        inside = (target[..., 0] >= 0) & (target[..., 0] < H) & (target[..., 1] >= 0) & (target[..., 1] < W)
        cell = np.clip(target[..., 0], 0, H - 1) * W + np.clip(target[..., 1], 0, W - 1)
        known_obstacle = self._flat[self._global_base + cell] == OCCUPIED
        agent_there = self._flat[self._trans_base + cell] == AGENT_IN_RANGE
        self.action_mask[:, :, :NUM_MOVES] = inside & ~known_obstacle & ~agent_there
        self.action_mask[:, :, STAY] = True
        self.action_mask[:, :, COMM] = self.within.sum(-1) > 1
        del B

    def radio_range(self, world: int, k: int) -> np.ndarray:
        """(H, W) bool: the cells within r_c of agent k in world `world` (where its transmission map can show an
        agent), by the same euclidean cell distance as the direct links."""
        y, x = self.pos[world, k]
        rows = (np.arange(self.height) - y) ** 2
        cols = (np.arange(self.width) - x) ** 2
        return rows[:, None] + cols[None, :] <= self.cfg.comm_cells**2

    def _clusters(self, comm: np.ndarray) -> np.ndarray:
        """(B, N, N) bool: k and j are in one communication cluster (chains of direct links between
        agents that chose comm). Non-communicating agents are alone."""
        link = self.within & comm[:, :, None] & comm[:, None, :]
        reach = link | self._eye
        for _ in range(max(1, int(np.ceil(np.log2(max(self.num_agents, 2)))))):
            reach = np.matmul(reach.astype(np.uint8), reach.astype(np.uint8)) > 0
        return reach

    def _merge(self, cluster: np.ndarray) -> np.ndarray:
        """Eq. 1: each member's global map becomes the union of its cluster's global maps.
        Maps hold the truth where known and 2 elsewhere, so the union is the cell-wise minimum."""
        gain = np.zeros((self.num_worlds, self.num_agents), dtype=np.int64)
        multi = cluster.sum(-1) > 1  # (B, N)
        rows = np.flatnonzero(multi.any(-1))
        if rows.size == 0:
            return gain
        g = self.maps[rows, :, GLOBAL].reshape(len(rows), self.num_agents, -1)  # (R, N, HW)
        merged = np.where(cluster[rows][..., None], g[:, None, :, :], UNKNOWN).min(axis=2)
        before = np.count_nonzero(g == UNKNOWN, axis=-1)
        after = np.count_nonzero(merged == UNKNOWN, axis=-1)
        self.maps[rows, :, GLOBAL] = merged.reshape(len(rows), self.num_agents, self.height, self.width)
        gain[rows] = before - after
        return gain

    # ------------------------------------------------------------------ step

    def step(self, actions: np.ndarray):
        actions = check_actions(actions)
        if actions.shape != (self.num_worlds, self.num_agents):
            raise ValueError(f"actions must have shape {(self.num_worlds, self.num_agents)}, got {actions.shape}")
        cfg, N = self.cfg, self.num_agents
        all_rows = self._world_ix
        _moved, collided = self._move(actions)
        team_before = np.count_nonzero(self.team_known.reshape(self.num_worlds, -1), axis=1)
        explore_gain, local_gain = self._sense(all_rows)
        team_gain = np.count_nonzero(self.team_known.reshape(self.num_worlds, -1), axis=1) - team_before
        self.unknown_in_global -= explore_gain
        self._refresh_links_and_masks()
        comm = actions == COMM
        cluster = self._clusters(comm)
        unknown_before_comm = self.unknown_in_global.copy()
        comm_gain = self._merge(cluster)
        self.unknown_in_global -= comm_gain
        # o_{k,j}: discoveries of k since its last comm with j (Eq. 14), then reset within clusters
        self.since_comm += local_gain[:, :, None] * ~self._eye
        others = cluster & ~self._eye
        cluster_discoveries = (self.since_comm * others).sum(-1)
        self.since_comm[others] = 0
        if comm_gain.any():
            # a merge may reveal a neighbour's known obstacles: masks follow the merged global map
            self._refresh_links_and_masks()
        counts = StepCounts(
            explore_gain=explore_gain,
            prev_explore_gain=self.prev_gain,
            comm=comm,
            comm_gain=comm_gain,
            unknown_before_comm=unknown_before_comm,
            cluster_discoveries=cluster_discoveries,
            stayed=actions == STAY,
            near_boundary=near_boundary(self.pos, self.height, self.width, cfg.sense_pad),
            collided=collided,
            team_gain=np.broadcast_to(team_gain[:, None], (self.num_worlds, N)),
        )
        rewards = step_rewards(counts, cfg, N, self.num_cells)
        self.prev_gain = explore_gain
        self.t += 1
        self.ig += comm_gain.sum(-1)
        self.collisions += collided.sum(-1)
        self.comm_events += (cluster.sum(-1) > 1).any(-1)
        self.coverage = self._coverage(all_rows)
        terminated = self.coverage >= cfg.coverage_target
        truncated = ~terminated & (self.t >= cfg.horizon)
        info: dict[str, Any] = {
            "explore_gain": explore_gain,
            "comm_gain": comm_gain,
            "collided": collided,
            "coverage": self.coverage.copy(),
        }
        done = terminated | truncated
        if done.any():
            info["final"] = self.episode_metrics(np.flatnonzero(done), terminated)
            if self.autoreset:
                for b in np.flatnonzero(done):
                    self._reset_world(int(b), None, None)
                self._refresh_links_and_masks()
        return self.obs(), rewards, terminated, truncated, info

    def episode_metrics(self, rows: np.ndarray, success: np.ndarray) -> dict[str, np.ndarray]:
        """Metrics of the worlds `rows` as they stand (call before they are reset): the per-map fields as arrays
        over `rows`, and "world" (the rows)."""
        return {"world": rows, **episode_record(
            n_steps=self.t[rows].copy(), success=np.asarray(success)[rows].copy(),
            jaccard=jaccard_of_local_maps(self.maps[rows, :, LOCAL]), ig=self.ig[rows].copy(),
            collisions=self.collisions[rows].copy(), comm_events=self.comm_events[rows].copy(),
            coverage=self.coverage[rows].copy())}

    def state(self) -> np.ndarray:
        """Centralised-critic state (B, 2, H, W) int8: team map (0/1/2) and agent ids + 1 at positions."""
        out = np.empty((self.num_worlds, 2, self.height, self.width), dtype=np.int8)
        out[:, 0] = np.where(self.team_known, self.truth, UNKNOWN)
        out[:, 1] = 0
        b = np.repeat(self._world_ix, self.num_agents)
        out[b, 1, self.pos[..., 0].ravel(), self.pos[..., 1].ravel()] = np.tile(
            np.arange(1, self.num_agents + 1, dtype=np.int8), self.num_worlds
        )
        return out
