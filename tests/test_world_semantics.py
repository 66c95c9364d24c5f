"""Hand-built scenarios that pin the paper's rules: collisions, sensing, clusters (Eq. 1), rewards."""

import numpy as np
import pytest

from dmarl_core.config import EnvConfig
from dmarl_sim.env import parallel_env
from dmarl_sim.metrics import jaccard_of_local_maps
from dmarl_sim.rewards import StepCounts, step_rewards

UP, RIGHT, DOWN, LEFT, STAY, COMM = 0, 2, 4, 6, 8, 9


def world(starts, grid=None, **overrides):
    cfg = EnvConfig(grid_size=20, num_agents=len(starts), horizon=50, **overrides)
    env = parallel_env(config=cfg)
    grid = np.zeros((20, 20), dtype=np.int8) if grid is None else grid
    env.reset(seed=0, options={"map": grid, "starts": np.array(starts)})
    return env


def act(env, *actions):
    return env.step({a: actions[k] for k, a in enumerate(env.possible_agents)})


def test_up_is_plus_y_and_sensing_is_a_5x5_square():
    env = world([[10, 10]])
    obs, *_ = act(env, UP)
    assert env.pos[0] == (11, 10)
    known = np.argwhere(obs["agent_0"]["maps"][0] != 2)
    assert known[:, 0].min() == 8 and known[:, 0].max() == 13  # rows 8..12 at start, 9..13 after
    assert known[:, 1].min() == 8 and known[:, 1].max() == 12


def test_moves_into_obstacle_off_map_or_onto_agents_fail_with_r_col():
    grid = np.zeros((20, 20), dtype=np.int8)
    grid[6, 5] = 1
    env = world([[5, 5], [0, 0], [10, 10], [10, 12]], grid=grid, reward_case=4)
    _, rew, *_ = act(env, UP, DOWN, RIGHT, LEFT)  # obstacle, off map, both onto (10, 11)
    assert env.pos == [(5, 5), (0, 0), (10, 10), (10, 12)]
    assert all(r == -10.0 for r in rew.values())
    # moving onto a cell another agent leaves in the same step also fails (conservative rule)
    env = world([[10, 10], [10, 11]])
    act(env, RIGHT, RIGHT)
    assert env.pos == [(10, 10), (10, 12)]


def test_multi_hop_cluster_merges_to_the_union_and_leaves_others_alone():
    # r_c = 10 cells: 0-1 and 1-2 are linked (distance 9), 0-2 are not (18); 3 is in range but silent
    env = world([[2, 2], [2, 11], [2, 19 - 0], [10, 11]])
    env.pos[2] = (2, 19)
    before = [g.copy() for g in env.global_]
    union = np.minimum.reduce(before[:3])
    _, rew, _, _, info = act(env, COMM, COMM, COMM, STAY)
    for k in range(3):
        np.testing.assert_array_equal(env.global_[k], union)
    np.testing.assert_array_equal(env.global_[3], before[3])
    gains = [info[f"agent_{k}"]["comm_gain"] for k in range(4)]
    assert gains[:3] == [int((b == 2).sum() - (union == 2).sum()) for b in before[:3]] and gains[3] == 0
    assert env.ig == sum(gains)


def test_out_of_range_agents_do_not_merge():
    env = world([[2, 2], [2, 13]])  # 11 cells apart > r_c
    before = [g.copy() for g in env.global_]
    _, rew, _, _, info = act(env, COMM, COMM)
    for k in range(2):
        np.testing.assert_array_equal(env.global_[k], before[k])
    assert env.comm_events == 0


def test_comm_without_gain_is_stationary_by_default():
    env = world([[10, 10], [10, 14]], reward_case=4)
    act(env, COMM, COMM)  # first merge gains
    _, rew, *_ = act(env, COMM, COMM)  # nothing new: counts as remaining stationary
    assert rew["agent_0"] == pytest.approx(-1.0)


def test_team_reward_pays_the_teams_new_cells_once_and_charges_every_step():
    env = world([[10, 10], [10, 12]], reward_case=5)  # sensing windows overlap: a cell both see counts once
    known = lambda: sum((loc != 2) for loc in env.local).astype(bool).sum()  # noqa: E731 (the team's union map)
    before = known()
    _, rew, *_ = act(env, UP, UP)
    gain = known() - before
    assert 0 < gain < 2 * 5  # each agent reveals a row of 5; the rows overlap in 3 cells
    expected = gain / (2 * env.cfg.e_max) - env.cfg.rewards.r_step
    assert rew["agent_0"] == rew["agent_1"] == pytest.approx(expected)
    _, rew, *_ = act(env, COMM, COMM)  # nothing new to the team: the step only costs
    assert rew["agent_0"] == rew["agent_1"] == pytest.approx(-env.cfg.rewards.r_step)


def counts(**kw):
    base = dict(explore_gain=0, prev_explore_gain=0, comm=False, comm_gain=0, unknown_before_comm=100,
                cluster_discoveries=0, stayed=False, near_boundary=False, collided=False, team_gain=0)
    base.update(kw)
    return StepCounts(**{k: np.array([v]) for k, v in base.items()})


@pytest.mark.parametrize("case,expected", [(1, 5 / 9), (2, 5 / 9), (3, 5 / 9), (4, 5 / 9)])
def test_exploration_reward_eq7(case, expected):
    cfg = EnvConfig(reward_case=case)
    assert step_rewards(counts(explore_gain=5), cfg, 4, 2500)[0] == pytest.approx(expected)


def test_reward_cases_on_one_comm_step():
    c = counts(comm=True, comm_gain=90, unknown_before_comm=900, prev_explore_gain=9,
               cluster_discoveries=2500 * 3, near_boundary=True)
    r = {k: float(step_rewards(c, EnvConfig(reward_case=k), 4, 2500)[0]) for k in (1, 2, 3, 4)}
    assert r[1] == pytest.approx(-1.0 - 0.2)  # r_bou + r_ndi; comm gained, so no r_rep
    assert r[2] == pytest.approx(0.1 - 1.2)  # + C / n_unknown
    assert r[3] == pytest.approx((9 / 9 + 0.6) * 0.1 - 1.2)  # Eq. 12
    assert r[4] == pytest.approx((1.0 + 0.8) * 90 / 9)  # Eq. 14 with o summing to (N-1) n^2; denominator e_max


def test_collision_reward_replaces_the_rest():
    c = counts(collided=True, explore_gain=9)
    assert step_rewards(c, EnvConfig(), 4, 2500)[0] == -10.0


def test_termination_at_coverage_target():
    grid = np.ones((20, 20), dtype=np.int8)
    grid[9:12, 5:15] = 0  # a 3 x 10 corridor
    env = world([[10, 5], [10, 14]], grid=grid, coverage_target=0.9)
    assert env.coverage == pytest.approx(18 / 30)
    _, _, term, trunc, info = act(env, RIGHT, LEFT)
    assert env.coverage == pytest.approx(24 / 30)
    assert not any(term.values())
    _, _, term, trunc, info = act(env, RIGHT, LEFT)
    assert all(term.values()) and not any(trunc.values())
    assert info["agent_0"]["episode"]["n_steps"] == 2 and env.agents == []


def test_jaccard_eq16():
    a = np.full((3, 4, 4), 2, dtype=np.int8)
    a[0, 0, :2] = 0
    a[1, 0, 1:3] = 0
    a[2, 3, 3] = 1
    # pairs: (0,1) 1/3, (0,2) 0, (1,2) 0
    assert jaccard_of_local_maps(a) == pytest.approx(1 / 9)


def test_a_world_too_large_for_memory_is_refused_before_anything_is_allocated():
    from dmarl_core.config import ConfigError

    EnvConfig(grid_size=1000)  # the largest world: 10^6 cells
    with pytest.raises(ConfigError, match="grid_size must be at most 1000 .*got 100000"):
        EnvConfig(grid_size=100000)  # 10^10 cells: numpy would ask for 112 GiB for the observation buffer
