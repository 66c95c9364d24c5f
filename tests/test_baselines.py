"""The classic baselines: tie-breaks, the oracles that share maps for free, and minpos-gain's utility."""

from pathlib import Path

import numpy as np
import pytest
import torch

from dmarl_core.cells import AGENT_IN_RANGE, FREE, OCCUPIED, UNKNOWN
from dmarl_core.config import EnvConfig
from dmarl_sim.baselines import Baseline
from dmarl_sim.batch_env import BatchEnv
from dmarl_sim.evaluation import evaluate
from dmarl_sim.testmaps import load_testset

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "case4"


def _trajectories(policy, cfg, cases, horizon=60):
    return evaluate(policy, cfg.replace(horizon=horizon), cases)["_recorded"]["trajectories"]


def test_tie_break_first_is_deterministic_and_random_depends_on_the_seed():
    cfg = EnvConfig()
    cases = load_testset(limit=1)

    def first_difference(a, b):  # the first step at which two runs' trajectories differ
        return int(np.flatnonzero((a != b).any(axis=(0, 2)))[0])

    first = [_trajectories(Baseline("frontier-nocomm", seed=s, tie_break="first"), cfg, cases) for s in (0, 1)]
    rand = [_trajectories(Baseline("frontier-nocomm", seed=s), cfg, cases) for s in (0, 1)]
    # a random tie-break splits seeds at the first tie; "first" only where a collision forces a random move
    # (measured on map_00: step 1 against step 33)
    assert first_difference(*rand) <= 3 and first_difference(*first) >= 20
    with pytest.raises(ValueError, match="tie_break must be"):
        Baseline("frontier", tie_break="last")


def test_oracle_baselines_plan_on_the_union_map_without_communicating():
    cfg = EnvConfig(horizon=1000)
    cases = load_testset(limit=2)
    oracle = evaluate(Baseline("frontier-oracle"), cfg, cases, record=None)
    alone = evaluate(Baseline("frontier-nocomm"), cfg, cases, record=None)
    assert oracle["action_shares"]["comm"] == 0 and oracle["comm_events"]["mean"] == 0
    # free sharing of the union map: far fewer steps than agents that share nothing (156 vs 284 on 25 maps)
    assert oracle["n_steps"]["mean"] < 0.8 * alone["n_steps"]["mean"]
    for name in ("minpos-oracle", "minpos-gain-oracle", "minpos-gain-range-oracle"):
        mp = evaluate(Baseline(name), cfg, cases[:1], record=None)
        assert mp["robustness"] == 1.0 and mp["action_shares"]["comm"] == 0, name


def test_the_range_oracle_merges_the_maps_of_a_chain_within_r_c_and_no_others():
    """Agents 0-1 and 1-2 within r_c (10 cells), 0-2 not: a chain, so 0, 1, 2 share one map; agent 3 far away
    keeps its own. Each agent's own sensing is all it had: the merge is the cell-wise union of the four views."""
    cfg = EnvConfig(grid_size=40, num_agents=4)
    env = BatchEnv(cfg, 1, autoreset=False)
    starts = np.array([[5, 5], [5, 13], [5, 21], [35, 35]])
    obs = env.reset(maps=[np.zeros((40, 40), np.int8)], starts=[starts])
    policy = Baseline("minpos-gain-range-oracle")
    policy.reset(env)
    policy.act(obs)
    known = policy._mem.known[0]
    own = obs.maps[0, :, 1]
    chain = own[:3].min(0)
    for k in range(3):
        np.testing.assert_array_equal(known[k], chain)
    np.testing.assert_array_equal(known[3], own[3])
    assert (chain == FREE).sum() == 3 * 25 and (own[0] == FREE).sum() == 25


def test_minpos_gain_leaves_a_small_pocket_for_a_large_unknown_area():
    """A corridor: one unknown cell two steps west, a wide unknown area four steps east. MinPos goes to the nearest
    frontier (west); minpos-gain trades two steps for the 15 unknown cells the eastern window would reveal."""
    cfg = EnvConfig(grid_size=20, num_agents=1)
    env = BatchEnv(cfg, 1, autoreset=False)
    obs = env.reset(maps=[np.zeros((20, 20), np.int8)], starts=[np.array([[10, 10]])])
    grid = np.full((20, 20), OCCUPIED, dtype=np.int8)
    grid[10, 7:15] = FREE
    grid[10, 7] = UNKNOWN  # the pocket: frontier cell (10, 8), two steps away
    grid[8:13, 15:20] = UNKNOWN  # the area: frontier cell (10, 14), four steps away
    obs.maps[0, 0, 1] = grid
    obs.maps[0, 0, 2] = 0
    obs.maps[0, 0, 2, 10, 10] = AGENT_IN_RANGE
    moves = {}
    for name in ("minpos", "minpos-gain"):
        policy = Baseline(name, comm_period=10**6)
        policy.reset(env)
        policy._mem.t[:] = 1
        moves[name] = int(policy.act(obs)[0, 0])
    assert moves == {"minpos": 6, "minpos-gain": 2}  # left (west) and right (east)
    # the learned frontier policy's candidates carry both targets: an actor that trusts the utility slot goes east
    # like minpos-gain, the warm start's teacher (MinPos over the same candidates, same planner) west like MinPos
    from dmarl_agent.frontier import PREFERENCE_NAMES, FrontierActor
    from dmarl_agent.policy import FrontierPolicy
    from dmarl_train.teacher import Teacher, TeacherPolicy

    actor = FrontierActor(16)
    with torch.no_grad():
        actor.preference[PREFERENCE_NAMES.index("is_utility_pick")] = 2.0  # +10 logits on the utility pick
    for teacher, expected in ((True, 6), (False, 2)):
        policy = TeacherPolicy(Teacher(), cfg, actor) if teacher else FrontierPolicy(actor, cfg, mode="greedy")
        policy.reset(env)
        moves[f"frontier, teacher={teacher}"] = int(policy.act(obs)[0, 0])
        assert moves[f"frontier, teacher={teacher}"] == expected, moves
