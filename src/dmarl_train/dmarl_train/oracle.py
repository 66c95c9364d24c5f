"""The privileged teacher of the distillation stage: the team-union oracle (`minpos-gain-oracle`'s rule, which
sees every agent's map and cell) choosing among a decentralised agent's *own* candidates.

For each agent row the oracle scores the agent's valid candidates on the team's union map: a candidate that is no
longer a frontier cell there (a teammate has mapped beyond it) is worth nothing; the others are ranked as MinPos
ranks against every agent (teammates with a shorter path to the cell first), then by path length on the union map
minus GAIN_WEIGHT x the unknown cells of the union map in its sensing window. Where none of the agent's
candidates is a frontier of the union map, the label is the candidate nearest (on the union map) to the cell the
oracle itself would go to. The oracle may also only correct a rule's choice: keep it where its cell is still a
frontier of the union map, else pick as above (what a teammate out of range has mapped is what the agent cannot
know). The labels are the trainer's only: no deployed agent sees the union map.
"""

from __future__ import annotations

import numpy as np

from dmarl_agent.frontier import Candidates
from dmarl_agent.frontier_layout import SENSE_SIDE, STAY_CHOICE
from dmarl_agent.frontier_scan import wavefront
from dmarl_core.cells import FREE, UNKNOWN
from dmarl_core.config import GAIN_WEIGHT
from dmarl_sim.baselines import frontier_cells, unknown_in_window

_RANK = 1e6  # one teammate closer outweighs any path length


def oracle_choices(cand: Candidates, state: np.ndarray, position: np.ndarray,
                   keep: np.ndarray | None = None) -> np.ndarray:
    """(M,) the oracle's candidate slot per agent row (STAY_CHOICE where an agent has no candidate).
    cand: the candidates of M = B x N rows (world-major); state: BatchEnv.state() (B, 2, H, W) int8, the union
    map and every agent's cell; position: (B, N, 2) [y, x]. `keep` (M,) candidate slots: the oracle only corrects
    them, keeping each where its cell is still a frontier of the union map (a teammate has not mapped it)."""
    B, N = position.shape[:2]
    M = B * N
    union = state[:, 0]
    free, unknown = union == FREE, union == UNKNOWN
    frontier = frontier_cells(union)
    gain = unknown_in_window(unknown, SENSE_SIDE).astype(np.float64)
    H, W = union.shape[1:]
    rows = np.arange(M)
    world = rows // N
    here = np.zeros((M, H, W), dtype=bool)
    pos = position.reshape(M, 2)
    here[rows, pos[:, 0], pos[:, 1]] = True
    dist = wavefront(np.ascontiguousarray(np.repeat(free, N, axis=0)), here).astype(np.float64)  # (M, H, W)
    team_dist = dist.reshape(B, N, H, W)

    # the oracle's own goal over every frontier cell of the union map
    closer = (team_dist[:, None, :] < team_dist[:, :, None]).sum(2).reshape(M, H, W)  # teammates nearer than k
    score = np.where(frontier[world] & np.isfinite(dist), closer * _RANK + dist - GAIN_WEIGHT * gain[world], np.inf)
    score[rows, pos[:, 0], pos[:, 1]] = np.inf

    cells = cand.cells.numpy()
    valid = cand.valid.numpy()
    cy, cx = cells[..., 0], cells[..., 1]
    on_cand = score[rows[:, None], cy, cx]
    on_cand = np.where(valid, on_cand, np.inf)
    choice = on_cand.argmin(1)
    if keep is not None:
        kept = (keep < len(valid[0])) & np.isfinite(on_cand[rows, np.minimum(keep, len(valid[0]) - 1)])
        choice = np.where(kept, keep, choice)

    lost = valid.any(1) & ~np.isfinite(on_cand).any(1)  # none of its candidates is a frontier of the union map
    if lost.any():
        goal = score[lost].reshape(int(lost.sum()), -1).argmin(1)
        has_goal = np.isfinite(score[lost].reshape(int(lost.sum()), -1).min(1))
        at_goal = np.zeros((int(lost.sum()), H, W), dtype=bool)
        at_goal[np.arange(len(goal)), goal // W, goal % W] = True
        to_goal = wavefront(np.ascontiguousarray(free[world[lost]]), at_goal).astype(np.float64)
        near_goal = to_goal[np.arange(len(goal))[:, None], cy[lost], cx[lost]]
        near_goal = np.where(valid[lost], near_goal, np.inf)
        fallback = np.where(has_goal & np.isfinite(near_goal).any(1), near_goal.argmin(1), cand.minpos_choice[lost])
        choice[lost] = fallback
    choice[~valid.any(1)] = STAY_CHOICE
    return choice.astype(np.int64)
