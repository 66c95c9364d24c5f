"""Distillation of the team-union oracle (DAgger): the oracle's label among an agent's own candidates, and a real
(tiny) DAgger run that learns from the labels, keeps its warm start and resumes to the same weights."""

import csv

import numpy as np
import pytest
import torch

from dmarl_agent.frontier import UTILITY_SLOT, FrontierMemory, candidates
from dmarl_agent.policy import load_policy
from dmarl_core.cells import FREE, OCCUPIED, UNKNOWN
from dmarl_core.config import EnvConfig
from dmarl_train.oracle import oracle_choices
from dmarl_train.teacher import Teacher
from dmarl_train.train_config import FrontierConfig, HappoConfig, PolicyConfig, RunConfig, TrainConfig
from dmarl_train.train_frontier import train_frontier


def corridor_world() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A 20 x 20 world whose only free cells are the corridor rows 9-11. Agent 0 at (10, 7) knows columns 4-15 of
    it (and its walls), so its frontiers are both ends; agent 1, far to the left at (10, 1), has mapped the left
    end. Returns agent 0's global map (1, H, W), the union state (1, 2, H, W) and the cells (1, 2, 2)."""
    truth = np.full((20, 20), OCCUPIED, dtype=np.int8)
    truth[9:12] = FREE
    own = np.full((20, 20), UNKNOWN, dtype=np.int8)
    own[8:13, 3:17] = truth[8:13, 3:17]
    own[9:12, 3] = own[9:12, 16] = UNKNOWN  # the corridor goes on beyond what agent 0 saw
    union = own.copy()
    union[8:13, 0:4] = truth[8:13, 0:4]  # agent 1 mapped the left end
    cells = np.array([[[10, 7], [10, 1]]])
    state = np.zeros((1, 2, 20, 20), dtype=np.int8)
    state[0, 0] = union
    state[0, 1, 10, 7], state[0, 1, 10, 1] = 1, 2
    return own[None], state, cells


def test_the_oracle_leaves_a_target_a_teammate_has_mapped_for_one_nobody_has():
    own, state, cells = corridor_world()
    c = candidates(own, np.zeros_like(own), cells[0, :1], FrontierMemory(1, 20, 20), np.array([False]), 10.0)
    assert bool(c.valid[0, UTILITY_SLOT]) and int(c.cells[0, UTILITY_SLOT, 1]) == 4, \
        "the rule goes to the nearer, left end"
    # a world of agent 0 alone as the candidates' rows: the oracle ranks against agent 1 through the state
    label = oracle_choices_for_first(c, state, cells)
    assert int(c.cells[0, label, 1]) == 15, "the oracle goes to the right end, the one nobody has mapped"


def oracle_choices_for_first(c, state, cells) -> int:
    """The oracle's label of agent 0, its candidates standing in for both rows of the world."""
    both = type(c)(*(torch.cat([x, x]) if torch.is_tensor(x) else np.concatenate([x, x]) for x in (
        c.cells, c.valid, c.features, c.context, c.dist, c.free, c.unknown, c.minpos_choice, c.arrived)))
    return int(oracle_choices(both, state, cells)[0])


def test_the_oracle_teacher_needs_the_union_state():
    own, _state, cells = corridor_world()
    memory = FrontierMemory(1, 20, 20)
    c = candidates(own, np.zeros_like(own), cells[0, :1], memory, np.array([False]), 10.0)
    with pytest.raises(ValueError, match="the oracle teacher needs the worlds' union state"):
        Teacher("oracle", 0).choices(c, memory, np.array([False]))


def tiny_dagger(out, total_steps: int, resume: bool = False) -> TrainConfig:
    return TrainConfig(
        env=EnvConfig(grid_size=16, num_agents=2, horizon=40, reward_case=5),
        run=RunConfig(total_steps=total_steps, num_worlds=2, out=str(out), eval_interval=2, eval_maps=2,
                      eval_horizon=40, checkpoint_interval=1, threads=1, seed=3, resume=resume,
                      log_tensorboard=False),
        policy=PolicyConfig(action_space="frontier", hidden=16),
        frontier=FrontierConfig(team_sizes=(2, 3), imitation_iterations=2, frontier_learner="dagger",
                                teacher_target="utility", teacher_comm_period=0, dagger_beta=0.5, dagger_decay=2,
                                dagger_buffer=2, dagger_epochs=2, ghost_steps=5, mate_windows=True),
        happo=HappoConfig(minibatches=1))


def test_a_dagger_run_fits_the_oracles_labels_keeps_its_warm_start_and_resumes_to_the_same_weights(tmp_path):
    whole = train_frontier(tiny_dagger(tmp_path / "whole", 5 * 2 * 40))
    rows = list(csv.DictReader((whole / "logs" / "metrics.csv").open()))
    dagger = [r for r in rows if r.get("charts/dagger_beta")]
    assert [float(r["charts/dagger_beta"]) for r in dagger] == [0.5, 0.25, 0.0]
    assert all(0 < float(r["charts/label_agreement"]) <= 1 for r in dagger)
    assert int(dagger[-1]["charts/dagger_samples"]) > int(dagger[0]["charts/dagger_samples"]), "the data aggregate"
    final = load_policy(whole).actor.state_dict()
    warm = load_policy(whole / "warm_start").actor.state_dict()
    assert any(not torch.equal(final[k], warm[k]) for k in final), "DAgger moved the weights"

    part = tmp_path / "part"
    train_frontier(tiny_dagger(part, 4 * 2 * 40))  # stops after the first DAgger iterations
    train_frontier(tiny_dagger(part, 5 * 2 * 40, resume=True))
    resumed = load_policy(part).actor.state_dict()
    for k in final:
        torch.testing.assert_close(resumed[k], final[k], rtol=0, atol=0, msg=k)


def test_dagger_settings_out_of_range_are_named():
    base = TrainConfig(policy=PolicyConfig(action_space="frontier"),
                       frontier=FrontierConfig(frontier_learner="dagger"))
    base.validate()
    for change, message in ((dict(hold_steps=4), "--frontier-learner dagger labels every step"),
                            (dict(dagger_beta=1.5), "--dagger-beta must be in \\[0, 1\\]"),
                            (dict(dagger_buffer=0), "--dagger-buffer must be >= 1")):
        with pytest.raises(ValueError, match=message):
            base.updated(**change).validate()
