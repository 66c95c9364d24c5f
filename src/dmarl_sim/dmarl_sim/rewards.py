"""The four reward functions of Sec. II-E/F (Eqs. 7-15), and a fifth of ours (a team reward), as pure functions
of per-agent step counts.

Every argument is an array of the same shape (one entry per agent, any batch shape). The counts come
from the world step; readings of the paper are in docs/semantics.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dmarl_core.config import EnvConfig


@dataclass(frozen=True)
class StepCounts:
    """What one step did for each agent; every field has the same shape (..., N)."""

    explore_gain: np.ndarray  # cells new to the agent's global map from its own sensing (Delta M_global)
    prev_explore_gain: np.ndarray  # explore_gain of the agent's previous step (Eq. 12)
    comm: np.ndarray  # bool, the agent chose comm (w_k)
    comm_gain: np.ndarray  # cells added to the agent's global map by the cluster merge (C_k)
    unknown_before_comm: np.ndarray  # unknown cells of the agent's global map just before the merge
    cluster_discoveries: np.ndarray  # sum over j != k of w_j q_j o_{k,j} (Eq. 14), before the reset
    stayed: np.ndarray  # bool, chose stay
    near_boundary: np.ndarray  # bool, the cell after the move is near the boundary
    collided: np.ndarray  # bool, the chosen move failed
    team_gain: np.ndarray  # cells new to the team's union map this step (the same for every agent of a world)


def stationary(counts: StepCounts, cfg: EnvConfig) -> np.ndarray:
    """r_rep applies to stay and, if configured, to a comm that gained nothing."""
    idle_comm = counts.comm & (counts.comm_gain == 0) if cfg.comm_without_gain_is_stay else False
    return counts.stayed | idle_comm


def step_rewards(counts: StepCounts, cfg: EnvConfig, num_agents: int, num_cells: int) -> np.ndarray:
    """Per-agent reward of the configured study case (float32, same shape as the counts)."""
    c = cfg.rewards
    e_max = float(cfg.e_max)
    if cfg.reward_case == 5:
        return team_reward(counts, cfg, num_agents)
    r_exp = counts.explore_gain / e_max  # Eq. 7
    denominator = np.full(r_exp.shape, e_max) if cfg.reward_case == 4 else counts.unknown_before_comm
    safe = np.maximum(denominator, 1)
    r_com = np.where(counts.comm & (denominator > 0), counts.comm_gain / safe, 0.0)  # Eq. 9
    r_rep = np.where(stationary(counts, cfg), c.r_rep, 0.0)
    r_bou = np.where(counts.near_boundary, c.r_bou, 0.0)
    r_ndi = np.where(r_exp < c.r_exp, -c.r_ndi, 0.0)
    case = cfg.reward_case
    if case == 1:  # Eq. 10
        total = r_exp + r_rep + r_bou + r_ndi
    elif case == 2:  # Eq. 11
        total = r_exp + r_com + r_rep + r_bou + r_ndi
    elif case == 3:  # Eqs. 12-13
        p = counts.prev_explore_gain / e_max + 0.6
        total = r_exp + p * r_com + r_rep + r_bou + r_ndi
    else:  # Eqs. 14-15
        p = counts.cluster_discoveries / (max(num_agents - 1, 1) * float(num_cells)) + 0.8
        total = r_exp + p * r_com + r_rep
    return np.where(counts.collided, c.r_col, total).astype(np.float32)


def team_reward(counts: StepCounts, cfg: EnvConfig, num_agents: int) -> np.ndarray:
    """Case 5 (ours, not the paper's): every agent is paid the team's new cells, per agent and sensing window,
    and charged r_step for every step until the team reaches the target coverage (the episode ends there). The
    gains of a run add up to about the same for every policy that finishes, so the return is, up to that and to
    discounting, -r_step x steps: it ranks policies as steps-to-target does (`dmarl reward-check`). No term for
    comm, stay or collisions: each costs the team a step, and that is all it costs."""
    gain = counts.team_gain / (float(num_agents) * float(cfg.e_max))
    return (gain - cfg.rewards.r_step).astype(np.float32)


def near_boundary(pos: np.ndarray, height: int, width: int, pad: int) -> np.ndarray:
    """A cell is near the boundary when its sensing window reaches past the map edge."""
    y, x = pos[..., 0], pos[..., 1]
    return (y < pad) | (x < pad) | (y > height - 1 - pad) | (x > width - 1 - pad)
