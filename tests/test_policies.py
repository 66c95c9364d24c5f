"""Policy inference: the centred features, evaluation modes and seeds, and the interface both policy kinds state
for the deployed agent."""

from pathlib import Path

import numpy as np
import pytest

from dmarl_agent.features import ObsLayout, actor_features
from dmarl_agent.policy import load_policy
from dmarl_core.actions import NUM_ACTIONS
from dmarl_core.cells import AGENT_IN_RANGE, FREE, OCCUPIED, UNKNOWN
from dmarl_core.config import EnvConfig
from dmarl_sim.evaluation import evaluate
from dmarl_sim.testmaps import load_testset

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "case4"


def test_centred_features_read_the_maps_around_the_agent():
    layout = ObsLayout(crop_radius=1, coarse=2, memory=True)
    h = w = 6
    local = np.full((h, w), UNKNOWN, np.int8)
    glob = np.full((h, w), UNKNOWN, np.int8)
    glob[0, 0], glob[0, 1], glob[1, 0] = FREE, OCCUPIED, FREE
    trans = np.zeros((h, w), np.int8)
    trans[0, 0] = trans[1, 1] = AGENT_IN_RANGE  # itself at (0, 0) and one other agent
    maps = np.stack([local, glob, trans])[None]
    visits = np.zeros((1, h, w), np.int32)
    visits[0, 0, 0] = 5
    x = actor_features(layout, maps, np.array([[0, 0]]), visits, np.array([3]), team_size=4)
    assert x.shape == (1, layout.actor_dim(h, w))
    crop = x[0, :6 * 9].reshape(6, 3, 3)  # channels x (dy, dx) with the agent at the centre [1, 1]
    free, occupied, unknown, _local_known, others, seen = crop
    assert free[1, 1] == 1 and occupied[1, 2] == 1 and free[2, 1] == 1 and unknown[2, 2] == 1
    assert occupied[0].all() and occupied[:, 0].all(), "cells off the map read as occupied"
    assert others[2, 2] == 1 and others.sum() == 1, "the agent itself is not among the others"
    assert seen[1, 1] == pytest.approx(0.5)  # 5 visits of 10
    vec = x[0, -(NUM_ACTIONS + 4):]
    assert vec[3] == 1 and vec[:NUM_ACTIONS].sum() == 1  # last action one-hot
    assert vec[NUM_ACTIONS + 2] == pytest.approx(1 / 4)  # agents in range / team size
    assert vec[NUM_ACTIONS + 3] == pytest.approx(3 / 36)  # known share of the global map


def _trajectories(policy, cfg, cases, horizon=60):
    return evaluate(policy, cfg.replace(horizon=horizon), cases)["_recorded"]["trajectories"]


def test_greedy_mode_ignores_the_seed_and_sampling_uses_it():
    cases = load_testset(limit=1)
    g0, g1 = (load_policy(MODEL, seed=s, mode="greedy") for s in (0, 1))
    np.testing.assert_array_equal(_trajectories(g0, g0.cfg, cases), _trajectories(g1, g1.cfg, cases))
    s0, s1 = (load_policy(MODEL, seed=s, mode="sample") for s in (0, 1))
    assert not np.array_equal(_trajectories(s0, s0.cfg, cases), _trajectories(s1, s1.cfg, cases))
    with pytest.raises(ValueError, match="evaluation mode must be one of"):
        load_policy(MODEL, mode="best")


def test_both_policy_kinds_state_the_deployed_interface():
    from dmarl_agent.agent_node import AgentBrain
    from dmarl_agent.frontier import FrontierActor
    from dmarl_agent.policy import DeployedPolicy, FrontierPolicy

    learned = load_policy(MODEL)
    frontier = FrontierPolicy(FrontierActor(16), EnvConfig(num_agents=3))
    for policy, team in ((learned, 4), (frontier, 3)):
        assert isinstance(policy, DeployedPolicy) and policy.team_size == team
        brain = AgentBrain(policy, team - 1)  # what the agent node runs
        local = np.full((50, 50), UNKNOWN, np.int8)
        local[20:25, 20:25] = FREE
        trans = np.zeros((50, 50), np.int8)
        trans[22, 22] = AGENT_IN_RANGE
        brain.observe(local, trans, (22, 22))
        brain.note_position()
        assert 0 <= brain.decide() < NUM_ACTIONS
    assert learned.meta["num_agents"] == 4  # the checkpoint's config travels with the loaded policy
    with pytest.raises(ValueError, match="agent id must be in 0..3"):
        AgentBrain(learned, 4)
