"""PettingZoo's own API and seed tests on the D-MARL env."""

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test
from pettingzoo.utils.conversions import parallel_to_aec

from dmarl_core.config import EnvConfig
from dmarl_sim.env import parallel_env

SMALL = dict(grid_size=14, num_agents=3, horizon=60)


@pytest.mark.parametrize("overrides", [SMALL, dict(SMALL, start_placement="clustered", reward_case=2)])
def test_parallel_api(overrides):
    parallel_api_test(parallel_env(**overrides), num_cycles=80)


def test_aec_api_through_conversion():
    api_test(parallel_to_aec(parallel_env(**SMALL)), num_cycles=80, verbose_progress=False)


def test_parallel_seed():
    parallel_seed_test(lambda: parallel_env(**SMALL), num_cycles=60)


def test_default_paper_world():
    env = parallel_env(render_mode="rgb_array")
    obs, _ = env.reset(seed=1)
    assert env.cfg == EnvConfig()
    assert len(obs) == 4
    o = obs["agent_0"]
    assert o["maps"].shape == (3, 50, 50) and o["maps"].dtype == np.int8
    assert env.observation_space("agent_0").contains(o)
    # 5x5 sensing: at most 25 cells known at the start, truth values where known
    known = o["maps"][0] != 2
    assert 9 <= known.sum() <= 25
    assert (o["maps"][0][known] == env.truth[known]).all()
    # transmission map marks the agent itself
    y, x = o["position"]
    assert o["maps"][2][y, x] == 1
    img = env.render()
    assert img.shape == (400, 400, 3) and img.dtype == np.uint8
    state = env.state()
    assert env.state_space.contains(state)


def test_same_seed_same_world_and_different_seed_differs():
    a, b, c = parallel_env(), parallel_env(), parallel_env()
    a.reset(seed=5), b.reset(seed=5), c.reset(seed=6)
    assert (a.truth == b.truth).all() and a.pos == b.pos
    assert not (a.truth == c.truth).all()
