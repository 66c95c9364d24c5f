"""The vectorized batch env and the PettingZoo reference env agree step by step."""

import numpy as np
import pytest

from dmarl_core.config import EnvConfig
from dmarl_sim.batch_env import BatchEnv
from dmarl_sim.env import parallel_env
from dmarl_sim.metrics import PER_MAP_FIELDS, map_record


@pytest.mark.parametrize(
    "overrides",
    [
        dict(reward_case=1),
        dict(reward_case=2, start_placement="clustered"),
        dict(reward_case=3, start_placement="clustered", num_agents=5, grid_size=30),
        dict(reward_case=4, start_placement="clustered", map_family="rooms", grid_size=32),
        dict(reward_case=4, comm_without_gain_is_stay=False, obstacle_density=0.35, grid_size=24, num_agents=6),
        dict(reward_case=5, start_placement="clustered", num_agents=3, grid_size=26),
    ],
)
def test_batch_matches_reference_step_by_step(overrides):
    cfg = EnvConfig(horizon=120, **overrides)
    seeds = [3, 4, 5]
    batch = BatchEnv(cfg, len(seeds), autoreset=False)
    bobs = batch.reset(seed=seeds)
    envs = [parallel_env(config=cfg) for _ in seeds]
    [e.reset(seed=s)[0] for e, s in zip(envs, seeds)]
    rng = np.random.default_rng(sum(seeds) + cfg.reward_case)
    merges = finals = 0
    for t in range(cfg.horizon):
        # comm-heavy random play so that clusters form often
        actions = np.where(rng.random((len(seeds), cfg.num_agents)) < 0.4, 9,
                           rng.integers(0, 9, size=(len(seeds), cfg.num_agents)))
        bobs, brew, bterm, btrunc, binfo = batch.step(actions)
        for b, env in enumerate(envs):
            if not env.agents:
                continue
            o, r, term, trunc, info = env.step({a: actions[b, k] for k, a in enumerate(env.possible_agents)})
            for k, a in enumerate(env.possible_agents):
                np.testing.assert_array_equal(o[a]["maps"], bobs.maps[b, k], err_msg=f"t={t} world={b} {a}")
                np.testing.assert_array_equal(o[a]["position"], bobs.position[b, k])
                np.testing.assert_array_equal(o[a]["action_mask"], bobs.action_mask[b, k])
                assert r[a] == pytest.approx(float(brew[b, k]), abs=1e-6), (t, b, a)
                assert term[a] == bool(bterm[b]) and trunc[a] == bool(btrunc[b])
                merges += info[a]["comm_gain"] > 0
                # the per-step trace: what each agent found, received and bumped into, and the team's coverage
                assert info[a]["explore_gain"] == binfo["explore_gain"][b, k], (t, b, a)
                assert info[a]["comm_gain"] == binfo["comm_gain"][b, k], (t, b, a)
                assert info[a]["collided"] == bool(binfo["collided"][b, k]), (t, b, a)
                assert info[a]["coverage"] == pytest.approx(float(binfo["coverage"][b]), abs=1e-12)
            np.testing.assert_array_equal(env.state(), batch.state()[b])
            if term["agent_0"] or trunc["agent_0"]:
                i = list(binfo["final"]["world"]).index(b)
                ref, got = map_record("m", env.final_metrics), map_record("m", binfo["final"], i)
                assert set(ref) == {"map", *PER_MAP_FIELDS}  # every field of the per-map record, both envs
                for key, kind in PER_MAP_FIELDS.items():  # floats to float32 precision (Jaccard's matmul)
                    assert ref[key] == (pytest.approx(got[key], rel=1e-6) if kind is float else got[key]), key
                finals += 1
    assert merges > 0, "the scenario never exercised a merge"
    assert finals == len(seeds)


def test_autoreset_draws_the_same_next_world_as_reset_without_seed():
    cfg = EnvConfig(grid_size=12, num_agents=2, horizon=5)
    batch = BatchEnv(cfg, 1, autoreset=True)
    batch.reset(seed=[9])
    env = parallel_env(config=cfg)
    env.reset(seed=9)
    for _ in range(5):
        batch.step(np.full((1, 2), 8))
        env.step({a: 8 for a in env.agents})
    env.reset()
    np.testing.assert_array_equal(batch.truth[0], env.truth)
    np.testing.assert_array_equal(batch.pos[0], np.array(env.pos))
