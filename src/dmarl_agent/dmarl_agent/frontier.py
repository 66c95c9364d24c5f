"""Learned frontier selection: the action space beside the paper's primitive one.

Each step an agent chooses one of up to MAX_CANDIDATES frontier targets of *its own* global map, or *stay*, or
*comm* (the paper's enhancement stays the policy's decision). A planner then turns the target into the next of
the 8 moves, so the world, the wire and the nodes are unchanged: agents still send one primitive action a step.

Candidates: the map is cut into BLOCK x BLOCK tiles; a tile's candidate is its frontier cell (known free, next to
an unknown cell) nearest to the agent by BFS over its known free cells; the nearest TILE_CANDIDATES tiles are
kept. One more slot holds the frontier cell a utility heuristic would take over *every* frontier cell (MinPos's
rank, then distance - GAIN_WEIGHT x unknown cells in its sensing window, the `minpos-gain` baseline's rule): what a
heuristic computes is a fair feature (issue #12), and the policy learns whether to follow it.
Everything an agent uses is its own: its global map, its transmission map (teammates within r_c now),
what it saw of teammates before (sightings, aged) and its own clock. A model trained with ghosts (`ghost_steps`)
also simulates, for that many steps, each teammate that left its range, moving on its own map to the frontier
cell of least distance - GAIN_WEIGHT x unknown cells in its window; the unknown cells such a ghost would see
count as claimed (not offered, not counted as gain) until a comm brings the real maps or CLAIM_STEPS pass:
without them an agent walks into areas a teammate it lost sight of is already mapping, the largest waste
docs/training.md measured. A model with `mate_windows` counts the unknown cells in the sensing window of every
teammate it sees in range as the team's (that teammate sensed them; coverage counts the union) and leaves them out
the same way. The last context input says a teammate just arrived in range (none was within one cell of it the
step before): both ends of a new link see it in the same step, so both can choose comm then. No agent index and no
team size enters a feature, so one network runs for any team and any map size. All worlds and agents are computed
in one call over the (M, H, W) stack, M = worlds x agents; the per-cell work (BFS, tiles, the utility pick) is
compiled (`frontier_scan`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from dmarl_core.actions import ACTION_DELTAS, COMM, NUM_MOVES, STAY, window_offsets
from dmarl_core.cells import AGENT_IN_RANGE, FREE, UNKNOWN
from dmarl_core.config import GAIN_WEIGHT

from .frontier_layout import (
    BLOCK,
    CANDIDATE_FEATURES,
    CLAIM_STEPS,
    COMM_CHOICE,
    COMM_PHASES,
    CONTEXT_FEATURES,
    DEFAULT_RULES,
    DIST_SCALE,
    HOLD_CHOICE,
    MAX_CANDIDATES,
    SENSE_RADIUS,
    SENSE_SIDE,
    SIGHT_DECAY,
    TILE_CANDIDATES,
    UTILITY_SLOT,
    WIDE_RADIUS,
    CandidateRules,
)
from .networks import MASKED_LOGIT

_NEVER = -1_000_000  # "never happened" step
MOVE_DELTAS = ACTION_DELTAS[:NUM_MOVES]  # (8, 2) [dy, dx]
SENSE_OFFSETS = window_offsets(SENSE_RADIUS)  # (25, 2) [dy, dx] of a sensing window
MOVE_PREFERENCE = np.array([0, 4, 1, 5, 2, 6, 3, 7])  # planner ties: straight moves first, then diagonals


@dataclass
class Candidates:
    """One step's choice set for M agents (rows)."""

    cells: torch.Tensor  # (M, K, 2) int64 [y, x] of each target (0 where invalid)
    valid: torch.Tensor  # (M, K) bool
    features: torch.Tensor  # (M, K, CANDIDATE_FEATURES) float32
    context: torch.Tensor  # (M, CONTEXT_FEATURES) float32
    dist: np.ndarray  # (M, H, W) BFS distance from the agent over its known free cells
    free: np.ndarray  # (M, H, W) bool, known free cells of the agent's global map
    unknown: np.ndarray  # (M, H, W) bool, unknown cells
    minpos_choice: np.ndarray  # (M,) index of the candidate MinPos would pick (for the warm start)
    arrived: np.ndarray  # (M,) bool, a teammate came into range this step (`FrontierMemory.arrivals`)


def unmatched(cells: np.ndarray, valid: np.ndarray, others: np.ndarray, others_valid: np.ndarray) -> np.ndarray:
    """(M, P) bool: the valid cells[m, p] (M, P, 2) with none of others[m] (M, Q, 2) within one cell (a teammate
    that was not there a step before, or is no longer)."""
    near = np.abs(cells[:, :, None, :] - others[:, None, :, :]).max(-1) <= 1  # (M, P, Q)
    return valid & ~(near & others_valid[:, None, :]).any(-1)


class FrontierMemory:
    """What each of M agents remembers: its clock, its last action and cell, its last comm, where it saw
    teammates (the step of the latest sighting per cell), the target it holds (a macro-action, `hold_steps`), and
    with `rules.ghost_steps` > 0 the teammates that left its range (ghosts) and the unknown cells they claimed, with
    `rules.mate_windows` the cells teammates in range sensed; and how its utility pick breaks ties."""

    def __init__(self, num: int, height: int, width: int, rules: CandidateRules = DEFAULT_RULES):
        self.t = np.zeros(num, dtype=np.int64)
        self.last_action = np.full(num, -1, dtype=np.int64)
        self.last_position = np.full((num, 2), -1, dtype=np.int64)
        self.last_comm = np.full(num, _NEVER, dtype=np.int64)
        self.unknown_at_comm = np.full(num, -1, dtype=np.int64)
        self.sighted = np.full((num, height, width), _NEVER, dtype=np.int64)
        self.target = np.full((num, 2), -1, dtype=np.int64)  # [y, x] of the held target, -1: none
        self.target_age = np.zeros(num, dtype=np.int64)  # steps since the target was chosen
        self.rules = rules
        self.seen_mates = np.zeros((num, 1, 2), dtype=np.int64)  # teammates in range last step, padded
        self.seen_mates_valid = np.zeros((num, 1), dtype=bool)
        if rules.ghost_steps:
            self.ghosts = np.full((num, 4, 3), -1, dtype=np.int64)  # (M, G, 3) [y, x, step it left], -1: empty
            self.claimed_at = np.full((num, height, width), _NEVER, dtype=np.int64)  # step a ghost claimed a cell
        if rules.mate_windows:
            self.mate_sensed = np.zeros((num, height, width), dtype=bool)  # cells a teammate in range sensed
        self.heading = np.full((num, 2), np.nan)  # [y, x] unit: the heading convention's (`assign_headings`)

    def assign_headings(self, index: np.ndarray, team_size: int) -> None:
        """Each row's heading for `rules.heading_cost`: agent index[m] of a team of `team_size` heads at the angle
        2 pi index / team_size (0: +x, the map's columns; a quarter turn: +y, its rows)."""
        angle = 2 * np.pi * np.asarray(index, dtype=np.float64) / team_size
        self.heading = np.stack([np.sin(angle), np.cos(angle)], 1)

    def move_canvas(self, dy: int, dx: int, height: int, width: int) -> None:
        """Put what is remembered on a larger map, whose cell [y + dy, x + dx] is cell [y, x] of the current one
        (a robot's SLAM map grows; `goal_explorer`)."""
        h, w = self.sighted.shape[1:]
        if dy < 0 or dx < 0 or dy + h > height or dx + w > width:
            raise ValueError(f"a {h} x {w} canvas does not fit at [{dy}, {dx}] in {height} x {width}")

        def placed(grid: np.ndarray, fill) -> np.ndarray:
            out = np.full((grid.shape[0], height, width), fill, dtype=grid.dtype)
            out[:, dy : dy + h, dx : dx + w] = grid
            return out

        def shifted(cells: np.ndarray, valid: np.ndarray) -> np.ndarray:
            return np.where(valid[..., None], cells + np.array([dy, dx]), cells)

        self.sighted = placed(self.sighted, _NEVER)
        if self.rules.ghost_steps:
            self.claimed_at = placed(self.claimed_at, _NEVER)
            self.ghosts[..., :2] = shifted(self.ghosts[..., :2], self.ghosts[..., 2] >= 0)
        if self.rules.mate_windows:
            self.mate_sensed = placed(self.mate_sensed, False)
        self.last_position = shifted(self.last_position, self.last_position[:, 0] >= 0)
        self.target = shifted(self.target, self.target[:, 0] >= 0)
        self.seen_mates = shifted(self.seen_mates, self.seen_mates_valid)

    def note_mate_windows(self, mates: np.ndarray, mates_valid: np.ndarray) -> None:
        """Mark the sensing window around every teammate seen now: those cells are on the teammate's map, so known
        to the team (coverage counts the union), even before a comm brings what they hold."""
        mm, pp = np.nonzero(mates_valid)
        H, W = self.mate_sensed.shape[1:]
        y = mates[mm, pp, 0][:, None] + SENSE_OFFSETS[None, :, 0]
        x = mates[mm, pp, 1][:, None] + SENSE_OFFSETS[None, :, 1]
        inside = (y >= 0) & (y < H) & (x >= 0) & (x < W)
        rows = np.broadcast_to(mm[:, None], y.shape)
        self.mate_sensed[rows[inside], y[inside], x[inside]] = True

    def arrivals(self, mates: np.ndarray, mates_valid: np.ndarray) -> np.ndarray:
        """(M,) bool: a teammate is in range now with none within one cell of it last step (it just came into
        range, or back: what it carries is new). Symmetric for two agents, so both can choose comm at once."""
        return np.asarray(unmatched(mates, mates_valid, self.seen_mates, self.seen_mates_valid).any(1))

    def follow_ghosts(self, mates: np.ndarray, mates_valid: np.ndarray, position: np.ndarray, comm_cells: float,
                      unknown_now: np.ndarray) -> None:
        """Before a decision: drop the claims of agents whose last comm brought cells (the maps now say what is
        known), turn each teammate seen last step with none within one cell of it now into a ghost there, and
        drop the ghosts that would be in range (the real ones would be seen) or older than ghost_steps."""
        news = (self.last_action == COMM) & (unknown_now < self.unknown_at_comm)
        self.claimed_at[news] = _NEVER
        prev = self.seen_mates
        for m, p in zip(*np.nonzero(unmatched(prev, self.seen_mates_valid, mates, mates_valid))):
            free_slots = np.flatnonzero(self.ghosts[m, :, 2] < 0)
            if free_slots.size == 0:
                self.ghosts = np.concatenate([self.ghosts, np.full_like(self.ghosts[:, :1], -1)], 1)
                free_slots = np.array([self.ghosts.shape[1] - 1])
            self.ghosts[m, free_slots[0]] = (prev[m, p, 0], prev[m, p, 1], self.t[m])
        offset = self.ghosts[:, :, :2] - position[:, None, :]
        aged = self.t[:, None] - self.ghosts[:, :, 2] >= self.rules.ghost_steps
        gone = ((offset**2).sum(-1) <= comm_cells**2) | aged
        self.ghosts[gone & (self.ghosts[:, :, 2] >= 0)] = -1

    def collided(self, position: np.ndarray) -> np.ndarray:
        """(M,) bool: the agent chose a move last step and is still on the same cell."""
        return (self.last_action >= 0) & (self.last_action < NUM_MOVES) & (self.last_position == position).all(1)

    def remember(self, actions: np.ndarray, position: np.ndarray, unknown: np.ndarray) -> None:
        comm = actions == COMM
        self.last_comm = np.where(comm, self.t, self.last_comm)
        self.unknown_at_comm = np.where(comm, unknown, self.unknown_at_comm)
        self.last_action = actions.astype(np.int64).copy()
        self.last_position = position.copy()
        self.t += 1


def teammates(trans: np.ndarray, position: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cells of the teammates each agent sees now: (M, P, 2) [y, x] padded, and (M, P) bool valid."""
    from .frontier_scan import teammate_cells  # numba loads on first use: a primitive policy's process never pays it

    # contiguous, as the set-up compiled it (a strided view of a batch would be a second compilation)
    return teammate_cells(np.ascontiguousarray(trans), position.astype(np.int64), AGENT_IN_RANGE)


def candidates(global_map: np.ndarray, trans: np.ndarray, position: np.ndarray, memory: FrontierMemory,
               comm_allowed: np.ndarray, comm_cells: float, tie_uniforms: np.ndarray | None = None) -> Candidates:
    """The choice set of M agents. global_map, trans: (M, H, W) int8; position: (M, 2); comm_allowed: (M,) bool;
    tie_uniforms: (M,) in [0, 1), which of the cells tied for the utility pick it is where `memory.rules.random_ties`
    (else the lowest index). Updates the sightings (and the ghosts) of `memory` with what the maps show now."""
    M, H, W = global_map.shape
    mates, mates_valid = teammates(trans, position)
    mm, pp = np.nonzero(mates_valid)
    memory.sighted[mm, mates[mm, pp, 0], mates[mm, pp, 1]] = memory.t[mm]

    from .frontier_scan import advance_ghosts, scan_candidates

    free, unknown = global_map == FREE, global_map == UNKNOWN
    unknown_now = unknown.reshape(M, -1).sum(1)
    open_unknown = unknown  # the unknown cells no teammate holds or claims: what the candidates are about
    if memory.rules.mate_windows:
        memory.note_mate_windows(mates, mates_valid)
        open_unknown = unknown & ~memory.mate_sensed
    arrived = memory.arrivals(mates, mates_valid)
    if memory.rules.ghost_steps:
        memory.follow_ghosts(mates, mates_valid, position, comm_cells, unknown_now)
        claim_after = memory.t - CLAIM_STEPS + 1
        advance_ghosts(free, unknown, memory.claimed_at, memory.ghosts, memory.t, claim_after, SENSE_RADIUS,
                       GAIN_WEIGHT)
        open_unknown = open_unknown & (memory.claimed_at < claim_after[:, None, None])
    memory.seen_mates, memory.seen_mates_valid = mates.copy(), mates_valid.copy()

    heading_cost = memory.rules.heading_cost
    if heading_cost and np.isnan(memory.heading).any():
        raise ValueError("the heading convention (heading_cost > 0) needs each agent's index: "
                         "FrontierMemory.assign_headings")
    heading = np.nan_to_num(memory.heading)
    ties = np.full(M, -1.0)  # < 0: the lowest index, as every model before random ties was trained
    if memory.rules.random_ties and tie_uniforms is not None:
        ties = np.asarray(tie_uniforms, dtype=np.float64)

    def scan(rows: np.ndarray | slice, unknown_cells: np.ndarray) -> list[np.ndarray]:
        return list(scan_candidates(
            free[rows], unknown_cells[rows], position[rows].astype(np.int64), mates[rows], mates_valid[rows],
            memory.sighted[rows], BLOCK, TILE_CANDIDATES, MAX_CANDIDATES, SENSE_RADIUS, WIDE_RADIUS, int(comm_cells),
            GAIN_WEIGHT, ties[rows], heading[rows], heading_cost))

    scanned = scan(slice(None), open_unknown)
    none = H * W + 1  # "no frontier cell" distance
    if open_unknown is not unknown:  # where teammates hold every frontier, the agent goes on with all of them
        rows = np.flatnonzero((scanned[2] >= none).all(1))
        if rows.size:
            for out, part in zip(scanned, scan(rows, unknown)):
                out[rows] = part
            open_unknown = open_unknown.copy()
            open_unknown[rows] = unknown[rows]
    dist, cells, cand_d, near, wide, seen_at = scanned
    unknown = open_unknown
    valid = cand_d < none
    d = np.where(valid, cand_d, 0).astype(np.float64)
    pick = cells[:, UTILITY_SLOT]
    is_pick = valid & (cells == pick[:, None]).all(-1) & valid[:, UTILITY_SLOT, None]

    # what a target would reveal: unknown cells in the sensing window and in a wider one around it
    g5 = near / SENSE_SIDE**2
    g15 = wide / (2 * WIDE_RADIUS + 1) ** 2

    # teammates in range now: straight-line (Chebyshev) distance to each target, and how many are closer than me
    cheb = np.maximum(np.abs(cells[:, :, None, 0] - mates[:, None, :, 0]),
                      np.abs(cells[:, :, None, 1] - mates[:, None, :, 1])).astype(np.float64)
    cheb = np.where(mates_valid[:, None, :], cheb, np.inf)  # (M, K, P)
    closer = (cheb < d[:, :, None]).sum(-1).astype(np.float64)
    nearest_mate = np.minimum(cheb.min(-1), DIST_SCALE)

    # teammates seen before: freshness of the latest sighting within r_c of each target
    near_fresh = np.exp(-(memory.t[:, None] - seen_at) / SIGHT_DECAY)

    # MinPos's pick among the candidates: fewest visible teammates closer, then the nearest
    minpos_key = np.where(valid, closer * none + d, np.inf)
    minpos_choice = minpos_key.argmin(1)
    minpos_rank = np.argsort(np.argsort(minpos_key, axis=1, kind="stable"), axis=1) / MAX_CANDIDATES
    features = np.stack([
        d / DIST_SCALE,
        (d - d[:, :1]) / DIST_SCALE,
        g5,
        g15,
        np.minimum(closer, 3) / 3,
        nearest_mate / DIST_SCALE,
        near_fresh,
        np.broadcast_to(np.arange(MAX_CANDIDATES) == 0, (M, MAX_CANDIDATES)),
        minpos_rank,
        minpos_rank == 0,
        is_pick,
    ], -1)
    features = np.where(valid[:, :, None], features, 0.0).astype(np.float32)

    new_since_comm = np.where(memory.unknown_at_comm >= 0, memory.unknown_at_comm - unknown_now, unknown_now)
    since_comm = np.minimum(memory.t - memory.last_comm, 20) / 20.0
    phase = np.eye(COMM_PHASES)[memory.t % COMM_PHASES]
    context = np.concatenate([np.stack([
        1.0 - unknown_now / float(H * W),
        np.minimum(mates_valid.sum(1), 3) / 3.0,
        comm_allowed,
        since_comm,
        memory.collided(position),
        valid.sum(1) / MAX_CANDIDATES,
        np.minimum(np.maximum(new_since_comm, 0), 200) / 200.0,
    ], 1), phase, arrived[:, None]], 1).astype(np.float32)
    return Candidates(torch.from_numpy(cells), torch.from_numpy(valid), torch.from_numpy(features),
                      torch.from_numpy(context), dist, free, unknown, minpos_choice, arrived)


def choice_mask(c: Candidates, comm_allowed: np.ndarray) -> torch.Tensor:
    """(M, NUM_CHOICES) bool: valid targets, stay always, comm when a teammate is within r_c."""
    fixed = torch.stack([torch.ones(len(comm_allowed), dtype=torch.bool), torch.from_numpy(comm_allowed)], 1)
    return torch.cat([c.valid, fixed], 1)


def first_steps(free: np.ndarray, unknown: np.ndarray, position: np.ndarray, target: np.ndarray,
                target_dist: np.ndarray) -> np.ndarray:
    """The first move of a shortest path from each agent to its target over known free cells: among the agent's
    neighbours one step nearer the target (a BFS from the target, as far as the agent), the one whose sensing
    window holds the most unknown cells (ties: straight moves first, then ACTION_DELTAS order).
    free, unknown: (M, H, W) bool; position, target: (M, 2); target_dist: (M,) BFS distance agent -> target.
    Returns (M,) move indices."""
    from .frontier_scan import steps_toward

    to_target, gain = steps_toward(free, unknown, position.astype(np.int64), target.astype(np.int64),
                                   target_dist.astype(np.float32), MOVE_DELTAS, SENSE_RADIUS)
    nearer = to_target == (target_dist - 1)[:, None]
    score = np.where(nearer, gain * 16 + (15 - MOVE_PREFERENCE)[None], -1)
    return score.argmax(1)


def held_targets(c: Candidates, memory: FrontierMemory, position: np.ndarray, hold_steps: int) -> np.ndarray:
    """(M,) bool: the agent still holds the target it chose (a macro-action): chosen fewer than `hold_steps` steps
    ago, not reached, and still a frontier cell it can reach (known free, an unknown 8-neighbour)."""
    M, H, W = c.free.shape
    target = memory.target
    held = (target[:, 0] >= 0) & (memory.target_age < hold_steps) & ~(target == position).all(1)
    rows = np.flatnonzero(held)
    if rows.size:
        y, x = target[rows, 0], target[rows, 1]
        ok = c.free[rows, y, x] & np.isfinite(c.dist[rows, y, x])
        near = np.zeros(rows.size, dtype=bool)
        for dy, dx in MOVE_DELTAS:
            ny, nx = np.clip(y + dy, 0, H - 1), np.clip(x + dx, 0, W - 1)
            near |= c.unknown[rows, ny, nx]
        held[rows] = ok & near
    return held


def choices_to_actions(c: Candidates, choice: np.ndarray, position: np.ndarray, action_mask: np.ndarray,
                       collided: np.ndarray, uniforms: np.ndarray, targets: np.ndarray | None = None) -> np.ndarray:
    """The planner: a chosen target becomes the first move of a shortest path to it over known free cells. After a
    failed move, or when that move is not allowed (a teammate stands there), a random allowed move (`uniforms`).
    `targets` (M, 2): the cell to go to where choice is HOLD_CHOICE (a held target)."""
    actions = np.where(choice == COMM_CHOICE, COMM, STAY).astype(np.int64)
    idx = np.flatnonzero((choice < MAX_CANDIDATES) | (choice == HOLD_CHOICE))
    if idx.size:
        slot = np.minimum(choice[idx], MAX_CANDIDATES - 1)
        target = np.where((choice[idx] == HOLD_CHOICE)[:, None], targets[idx] if targets is not None else 0,
                          c.cells.numpy()[idx, slot])
        target_dist = c.dist[idx, target[:, 0], target[:, 1]]
        move = first_steps(c.free[idx], c.unknown[idx], position[idx], target, target_dist)
        moves = np.asarray(action_mask[:, :NUM_MOVES]).astype(bool)
        actions[idx] = move
        stuck = idx[collided[idx] | ~moves[idx, move]]
        for m in stuck:
            allowed = np.flatnonzero(moves[m])
            actions[m] = allowed[min(int(uniforms[m] * len(allowed)), len(allowed) - 1)] if allowed.size else STAY
    return actions


def _mlp(i: int, h: int, o: int, gain: float = 2**0.5) -> nn.Sequential:
    first, last = nn.Linear(i, h), nn.Linear(h, o)
    layers: list[nn.Module] = [first, nn.ReLU(), last]
    for layer, g in ((first, 2**0.5), (last, gain)):
        nn.init.orthogonal_(layer.weight, g)
        nn.init.zeros_(layer.bias)
    return nn.Sequential(*layers)


class CandidateEncoder(nn.Module):
    """Candidates and context -> per-candidate embeddings (one self-attention layer, padding masked) and a
    pooled agent embedding. Permutation-equivariant over candidates; no agent index anywhere."""

    def __init__(self, hidden: int):
        super().__init__()
        self.cand = _mlp(CANDIDATE_FEATURES, hidden, hidden)
        self.ctx = _mlp(CONTEXT_FEATURES, hidden, hidden)
        self.attn = nn.MultiheadAttention(hidden, 4, batch_first=True)

    def forward(self, feats: torch.Tensor, context: torch.Tensor, valid: torch.Tensor):
        ctx = self.ctx(context)
        e = torch.relu(self.cand(feats) + ctx[:, None])
        pad = ~valid
        pad = pad & ~(pad.all(1, keepdim=True) & (torch.arange(pad.shape[1]) == 0))  # a row with none keeps one key
        a, _ = self.attn(e, e, e, key_padding_mask=pad, need_weights=False)
        e = e + a
        w = valid.float()[:, :, None]
        pooled = (e * w).sum(1) / w.sum(1).clamp(min=1.0)
        return e, torch.cat([ctx, pooled], -1)


PREFERENCE_SIZE = CANDIDATE_FEATURES + 2  # a weight per candidate feature, then biases of stay and comm
PREFERENCE_NAMES = ("distance", "excess_distance", "unknown_5x5", "unknown_15x15", "closer_teammates",
                    "nearest_teammate", "teammate_sighting", "is_nearest", "minpos_rank", "is_minpos",
                    "is_utility_pick", "stay", "comm")  # the features of `candidates`, in order, then the biases
assert len(PREFERENCE_NAMES) == PREFERENCE_SIZE
# logits per unit of a feature's weight: a perturbation of the evolution-strategies stage can then outweigh the
# margins the warm start leaves between candidates (several logits); the stay and comm biases are plain logits
PREFERENCE_GAIN = 5.0


class FrontierActor(nn.Module):
    """pi(choice | candidates, context): a logit per candidate (pointer over the set) plus stay and comm.

    `preference` adds a linear term to those logits: PREFERENCE_GAIN x w . features for each candidate, b_stay,
    b_comm. It starts at zero, the warm start fits it with the rest, and it is all the evolution-strategies stage
    of `train_frontier` learns (the coordinates `es_search` names); a caller may pass one preference per row
    instead (the ES population, evaluated in one batch)."""

    def __init__(self, hidden: int = 64):
        super().__init__()
        self.encoder = CandidateEncoder(hidden)
        self.point = _mlp(hidden, hidden, 1, 0.01)
        self.fixed = _mlp(2 * hidden, hidden, 2, 0.01)
        self.preference = nn.Parameter(torch.zeros(PREFERENCE_SIZE))

    def forward(self, feats: torch.Tensor, context: torch.Tensor, mask: torch.Tensor,
                preference: torch.Tensor | None = None) -> torch.Tensor:
        """feats (M, K, F), context (M, C), mask (M, K+2), preference (M, F+2) or None (the actor's own)."""
        e, agent = self.encoder(feats, context, mask[:, :MAX_CANDIDATES])
        pref = (self.preference if preference is None else preference).expand(len(feats), PREFERENCE_SIZE)
        weights = PREFERENCE_GAIN * pref[:, :CANDIDATE_FEATURES]
        point = self.point(e)[..., 0] + torch.einsum("mkf,mf->mk", feats, weights)
        logits = torch.cat([point, self.fixed(agent) + pref[:, CANDIDATE_FEATURES:]], -1)
        return torch.where(mask, logits, torch.full_like(logits, MASKED_LOGIT))


class FrontierCritic(nn.Module):
    """V_k for each agent of a team of any size: its own embedding, the team's mean embedding and the world's
    coverage and clock. feats: (B, N, K, F), context: (B, N, C), valid: (B, N, K), world: (B, 2) -> (B, N)."""

    def __init__(self, hidden: int = 64):
        super().__init__()
        self.encoder = CandidateEncoder(hidden)
        self.head = _mlp(4 * hidden + 2, hidden, 1, 1.0)

    def forward(self, feats, context, valid, world) -> torch.Tensor:
        B, N = context.shape[:2]
        _, agent = self.encoder(feats.flatten(0, 1), context.flatten(0, 1), valid.flatten(0, 1))
        agent = agent.view(B, N, -1)
        team = agent.mean(1, keepdim=True).expand(-1, N, -1)
        return self.head(torch.cat([agent, team, world[:, None].expand(-1, N, -1)], -1))[..., 0]


TEAM_MAP_CHANNELS = 5  # the union map's free, occupied and unknown cells, every agent's cell, every held target
TEAM_POOL = 4  # the map features are pooled to TEAM_POOL x TEAM_POOL cells: any map size gives one width


def team_map_planes(state: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """(S, TEAM_MAP_CHANNELS, H, W) float planes from BatchEnv.state() rows (S, 2, H, W) int8 and the agents' held
    targets (S, N, 2) (-1: none)."""
    team, agents = state[:, 0].long(), state[:, 1]
    S, H, W = team.shape
    planes = torch.zeros(S, TEAM_MAP_CHANNELS, H, W)
    planes[:, :3] = torch.nn.functional.one_hot(team, 3).permute(0, 3, 1, 2).float()  # FREE, OCCUPIED, UNKNOWN
    planes[:, 3] = (agents > 0).float()
    rows, k = torch.nonzero(targets[..., 0] >= 0, as_tuple=True)
    planes[rows, 4, targets[rows, k, 0], targets[rows, k, 1]] = 1.0
    return planes


class TeamCritic(nn.Module):
    """A centralized critic (training only, never deployed): V_k from what no agent knows alone, the team's union
    map with every agent's cell and held target (a small CNN, pooled to a fixed size), beside agent k's own
    embedding, the team's mean embedding, k's cell and target, and the world's coverage and clock.
    feats (B, N, K, F), context (B, N, C), valid (B, N, K), world (B, 2), state (B, 2, H, W) int8,
    positions (B, N, 2), targets (B, N, 2) -> (B, N)."""

    def __init__(self, hidden: int = 64):
        super().__init__()
        self.encoder = CandidateEncoder(hidden)
        self.maps = nn.Sequential(nn.Conv2d(TEAM_MAP_CHANNELS, 16, 3, stride=2, padding=1), nn.ReLU(),
                                  nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(),
                                  nn.AdaptiveAvgPool2d(TEAM_POOL), nn.Flatten(),
                                  nn.Linear(32 * TEAM_POOL**2, hidden), nn.ReLU())
        self.head = _mlp(5 * hidden + 6, hidden, 1, 1.0)

    def forward(self, feats, context, valid, world, state, positions, targets) -> torch.Tensor:
        B, N = context.shape[:2]
        H, W = state.shape[-2:]
        _, agent = self.encoder(feats.flatten(0, 1), context.flatten(0, 1), valid.flatten(0, 1))
        agent = agent.view(B, N, -1)
        team = agent.mean(1, keepdim=True).expand(-1, N, -1)
        maps = self.maps(team_map_planes(state, targets))[:, None].expand(-1, N, -1)
        scale = torch.tensor([H, W], dtype=torch.float32)
        own = torch.cat([positions / scale, torch.where(targets >= 0, targets / scale, -1.0)], -1)
        return self.head(torch.cat([agent, team, maps, own, world[:, None].expand(-1, N, -1)], -1))[..., 0]

