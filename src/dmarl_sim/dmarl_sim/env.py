"""D-MARL exploration world as a PettingZoo ParallelEnv (the readable reference implementation).

Agents `agent_0 .. agent_{N-1}` explore an unknown n x n occupancy grid (0 free, 1 occupied, 2 unexplored).

Each agent observes (a Dict):
  - ``maps``: int8 (3, H, W) in the global frame, indexed [y, x], row 0 at the bottom:
      0 its local map (what it sensed itself), 1 its global map (local + what communication brought),
      2 its transmission map (1 at the cells of every agent within r_c of it, itself included; 0 elsewhere);
  - ``position``: int64 (2,) its cell [y, x];
  - ``action_mask``: int8 (10,) 1 for actions that can succeed given what it knows (see docs/semantics.md).

Each agent acts with Discrete(10), the order of Eq. 6: 0 up, 1 up-right, 2 right, 3 down-right, 4 down,
5 down-left, 6 left, 7 up-left, 8 stay, 9 comm. Moves into obstacles, off the map or onto another agent
fail (the agent stays, r_col). Agents that choose comm and are linked by chains of direct links
(distance <= r_c) form a cluster whose members' global maps all become their union (Eq. 1).
Rewards are those of the configured study case (Sec. II-F). All agents terminate together when the team
knows `coverage_target` of the free cells, and are truncated at the horizon.

All randomness (maps and starts) comes from ``self.np_random``, seeded by ``reset(seed=...)``.
This module loops over agents for clarity; `dmarl_sim.batch_env` is the vectorized twin.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from dmarl_core.actions import ACTION_DELTAS, COMM, NUM_ACTIONS, NUM_MOVES, STAY, check_actions
from dmarl_core.cells import AGENT_IN_RANGE, FREE, UNKNOWN
from dmarl_core.config import EnvConfig
from dmarl_core.maps import check_map, check_starts, generate_map, sample_starts
from dmarl_core.masks import action_mask

from .metrics import episode_record, jaccard_of_local_maps
from .render import render_world
from .rewards import StepCounts, near_boundary, step_rewards


def parallel_env(render_mode: str | None = None, config: EnvConfig | None = None, **overrides: Any) -> DMARLEnv:
    """Build the env from an EnvConfig and/or keyword overrides of its fields."""
    cfg = config or EnvConfig()
    if overrides:
        cfg = cfg.replace(**overrides)
    return DMARLEnv(cfg, render_mode=render_mode)


class DMARLEnv(ParallelEnv):
    metadata = {"name": "dmarl_v0", "render_modes": ["rgb_array"], "is_parallelizable": True}

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.cfg = cfg = config or EnvConfig()
        self.render_mode = render_mode
        self.possible_agents = [f"agent_{k}" for k in range(cfg.num_agents)]
        self.agents: list[str] = []
        self._build_spaces(cfg.grid_size, cfg.grid_size)
        self.np_random, _ = seeding.np_random(None)

    def _build_spaces(self, height: int, width: int) -> None:
        self.height, self.width = height, width
        obs_space = spaces.Dict(
            {
                "maps": spaces.Box(0, 2, shape=(3, height, width), dtype=np.int8),
                "position": spaces.Box(0, max(height, width) - 1, shape=(2,), dtype=np.int64),
                "action_mask": spaces.Box(0, 1, shape=(NUM_ACTIONS,), dtype=np.int8),
            }
        )
        self._observation_spaces = {a: obs_space for a in self.possible_agents}
        self._action_spaces = {a: spaces.Discrete(NUM_ACTIONS) for a in self.possible_agents}
        self.state_space = spaces.Box(0, max(2, self.cfg.num_agents), shape=(2, height, width), dtype=np.int8)

    def observation_space(self, agent: str) -> spaces.Space:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self._action_spaces[agent]

    # ------------------------------------------------------------------ reset

    def reset(self, seed: int | None = None, options: dict | None = None):
        """options: {"map": (H, W) 0/1 array, "starts": (N, 2) [y, x]} to fix the world."""
        if seed is not None:
            self.np_random, _ = seeding.np_random(seed)
        cfg, rng = self.cfg, self.np_random
        options = options or {}
        if options.get("map") is not None:
            truth = check_map(options["map"])
        else:
            truth = generate_map(rng, cfg.grid_size, cfg.obstacle_density, cfg.map_family)
        if truth.shape != (self.height, self.width):
            self._build_spaces(*truth.shape)
        if options.get("starts") is not None:
            starts = check_starts(truth, options["starts"], cfg.num_agents)
        else:
            starts = sample_starts(rng, truth, cfg.num_agents, cfg.start_placement, cfg.comm_cells)
        N = cfg.num_agents
        self.truth = truth
        self.pos = [tuple(int(v) for v in p) for p in starts]
        self.local = [np.full(truth.shape, UNKNOWN, dtype=np.int8) for _ in range(N)]
        self.global_ = [np.full(truth.shape, UNKNOWN, dtype=np.int8) for _ in range(N)]
        self.since_comm = np.zeros((N, N), dtype=np.int64)
        self.prev_gain = np.zeros(N, dtype=np.int64)
        self.t = 0
        self.ig = 0
        self.collisions = 0
        self.comm_events = 0
        self.trajectories = [[p] for p in self.pos]
        for k in range(N):
            self._sense(k)
        self.coverage = self._coverage()
        self.agents = list(self.possible_agents)
        obs = self._observations()
        return obs, {a: {} for a in self.agents}

    # ------------------------------------------------------------------ pieces

    def _window(self, k: int) -> tuple[slice, slice]:
        y, x = self.pos[k]
        p = self.cfg.sense_pad
        return slice(max(0, y - p), min(self.height, y + p + 1)), slice(max(0, x - p), min(self.width, x + p + 1))

    def _sense(self, k: int) -> tuple[int, int]:
        """Copy the truth of agent k's square into its maps; returns (new in global, new in local)."""
        win = self._window(k)
        new_global = int((self.global_[k][win] == UNKNOWN).sum())
        new_local = int((self.local[k][win] == UNKNOWN).sum())
        self.local[k][win] = self.truth[win]
        self.global_[k][win] = self.truth[win]
        return new_global, new_local

    def _in_range(self, k: int, j: int) -> bool:
        (yk, xk), (yj, xj) = self.pos[k], self.pos[j]
        return (yk - yj) ** 2 + (xk - xj) ** 2 <= self.cfg.comm_cells**2

    def _transmission_map(self, k: int) -> np.ndarray:
        trans = np.zeros(self.truth.shape, dtype=np.int8)
        for j in range(self.cfg.num_agents):
            if self._in_range(k, j):
                trans[self.pos[j]] = AGENT_IN_RANGE
        return trans

    def _clusters(self, comm: list[bool]) -> list[list[int]]:
        """Connected components of the direct links among agents that chose comm."""
        N = self.cfg.num_agents
        seen, clusters = set(), []
        for k in range(N):
            if not comm[k] or k in seen:
                continue
            members, todo = [], [k]
            seen.add(k)
            while todo:
                i = todo.pop()
                members.append(i)
                for j in range(N):
                    if comm[j] and j not in seen and self._in_range(i, j):
                        seen.add(j)
                        todo.append(j)
            clusters.append(sorted(members))
        return clusters

    def _team_known(self) -> np.ndarray:
        """(H, W) bool: cells of the team's union map (any agent's local map knows them)."""
        team_known = np.zeros(self.truth.shape, dtype=bool)
        for local in self.local:
            team_known |= local != UNKNOWN
        return team_known

    def _coverage(self) -> float:
        team_known = self._team_known()
        free = self.truth == FREE
        return float((team_known & free).sum() / free.sum())

    def _observations(self) -> dict[str, dict[str, np.ndarray]]:
        obs = {}
        for k, agent in enumerate(self.agents):
            maps = np.stack([self.local[k], self.global_[k], self._transmission_map(k)])
            obs[agent] = {
                "maps": maps,
                "position": np.array(self.pos[k], dtype=np.int64),
                "action_mask": action_mask(self.global_[k], maps[2], self.pos[k]),
            }
        return obs

    # ------------------------------------------------------------------ step

    def step(self, actions: dict[str, int]):
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset()")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for {missing}")
        cfg, N = self.cfg, self.cfg.num_agents
        act = check_actions(np.array([int(np.asarray(actions[a]).item()) for a in self.possible_agents]))

        # 1. simultaneous moves
        targets: list[tuple[int, int] | None] = []
        for k in range(N):
            if act[k] < NUM_MOVES:
                dy, dx = ACTION_DELTAS[act[k]]
                targets.append((self.pos[k][0] + int(dy), self.pos[k][1] + int(dx)))
            else:
                targets.append(None)
        collided = np.zeros(N, dtype=bool)
        new_pos = list(self.pos)
        for k in range(N):
            tgt = targets[k]
            if tgt is None:
                continue
            inside = 0 <= tgt[0] < self.height and 0 <= tgt[1] < self.width
            blocked = (
                not inside
                or self.truth[tgt] != FREE
                or any(self.pos[j] == tgt for j in range(N) if j != k)
                or any(targets[j] == tgt for j in range(N) if j != k)
            )
            if blocked:
                collided[k] = True
            else:
                new_pos[k] = tgt
        self.pos = new_pos
        for k in range(N):
            self.trajectories[k].append(self.pos[k])

        # 2. sensing
        team_before = int(self._team_known().sum())
        explore_gain = np.zeros(N, dtype=np.int64)
        local_gain = np.zeros(N, dtype=np.int64)
        for k in range(N):
            explore_gain[k], local_gain[k] = self._sense(k)
        team_gain = int(self._team_known().sum()) - team_before

        # 3. communication clusters and Eq. 1
        comm = [bool(a == COMM) for a in act]
        unknown_before_comm = np.array([int((g == UNKNOWN).sum()) for g in self.global_], dtype=np.int64)
        comm_gain = np.zeros(N, dtype=np.int64)
        clusters = self._clusters(comm)
        for members in clusters:
            if len(members) < 2:
                continue
            union = np.minimum.reduce([self.global_[j] for j in members])  # truth where known, else 2
            for j in members:
                comm_gain[j] = int((self.global_[j] == UNKNOWN).sum() - (union == UNKNOWN).sum())
                self.global_[j] = union.copy()
        # o_{k,j}: discoveries of k since its last comm with j
        for k in range(N):
            for j in range(N):
                if j != k:
                    self.since_comm[k, j] += local_gain[k]
        cluster_discoveries = np.zeros(N, dtype=np.int64)
        for members in clusters:
            for k in members:
                for j in members:
                    if j != k:
                        cluster_discoveries[k] += self.since_comm[k, j]
            for k in members:
                for j in members:
                    if j != k:
                        self.since_comm[k, j] = 0

        # 4. rewards, termination
        counts = StepCounts(
            explore_gain=explore_gain,
            prev_explore_gain=self.prev_gain,
            comm=np.array(comm),
            comm_gain=comm_gain,
            unknown_before_comm=unknown_before_comm,
            cluster_discoveries=cluster_discoveries,
            stayed=act == STAY,
            near_boundary=near_boundary(np.array(self.pos), self.height, self.width, cfg.sense_pad),
            collided=collided,
            team_gain=np.full(N, team_gain),
        )
        reward = step_rewards(counts, cfg, N, self.height * self.width)
        self.prev_gain = explore_gain
        self.t += 1
        self.ig += int(comm_gain.sum())
        self.collisions += int(collided.sum())
        self.comm_events += int(any(len(m) > 1 for m in clusters))
        self.coverage = self._coverage()
        terminated = self.coverage >= cfg.coverage_target
        truncated = (not terminated) and self.t >= cfg.horizon
        obs = self._observations()
        rewards = {a: float(reward[k]) for k, a in enumerate(self.agents)}
        info: dict[str, dict[str, Any]] = {
            a: {
                "explore_gain": int(explore_gain[k]),
                "comm_gain": int(comm_gain[k]),
                "collided": bool(collided[k]),
                "coverage": self.coverage,
            }
            for k, a in enumerate(self.agents)
        }
        terms = {a: bool(terminated) for a in self.agents}
        truncs = {a: bool(truncated) for a in self.agents}
        if terminated or truncated:
            self.final_metrics = self.episode_metrics(success=bool(terminated))
            for a in self.agents:
                info[a]["episode"] = self.final_metrics
            self.agents = []
        return obs, rewards, terms, truncs, info

    def episode_metrics(self, success: bool) -> dict[str, Any]:
        jaccard = float(jaccard_of_local_maps(np.stack(self.local)))
        return episode_record(n_steps=self.t, success=success, jaccard=jaccard, ig=self.ig,
                              collisions=self.collisions, comm_events=self.comm_events, coverage=self.coverage)

    def state(self) -> np.ndarray:
        """(2, H, W) int8: the team map (union of local maps, 0/1/2) and agent id + 1 at each position."""
        team = np.minimum.reduce(self.local)
        agents = np.zeros(self.truth.shape, dtype=np.int8)
        for k, p in enumerate(self.pos):
            agents[p] = k + 1
        return np.stack([team, agents])

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return render_world(self.truth, np.minimum.reduce(self.local), np.array(self.pos))

    def close(self) -> None:
        pass
