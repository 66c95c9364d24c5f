"""The one rollout loop and the records built on it: per-map records, action shares, returns and steps to the
target, the Table-I summary's censoring rules and its Markdown table; map files (P2, negate) and the simulator's
choice of world; the generated launch file; docs/results.md regenerated from a models folder."""

import json

import numpy as np
import pytest

from dmarl_core.actions import COMM, NUM_MOVES, STAY
from dmarl_core.config import EnvConfig
from dmarl_core.maps import MapFileError, generate_map, read_map_yaml, write_map_yaml
from dmarl_sim.baselines import Baseline
from dmarl_sim.batch_env import BatchEnv
from dmarl_sim.evaluation import table
from dmarl_sim.metrics import PER_MAP_FIELDS, summarize
from dmarl_sim.rollout import Rollout, action_counts
from dmarl_sim.testmaps import load_testset

CFG = EnvConfig(horizon=60)


def _env(cases, cfg=CFG):
    env = BatchEnv(cfg, len(cases), autoreset=False)
    env.reset(maps=[c.grid for c in cases], starts=[c.starts for c in cases])
    return env


def test_a_rollout_runs_every_world_to_its_end_and_counts_only_live_worlds():
    cases = load_testset(limit=3)
    cfg = CFG.replace(coverage_target=0.3)  # the worlds finish at different steps
    env = _env(cases, cfg)
    policy = Baseline("minpos", seed=0)
    policy.reset(env)
    counts = np.zeros(3, dtype=np.int64)
    finished_at, frozen = {}, {}
    rollout = Rollout(env, lambda obs, _t: policy.act(obs), names=[c.name for c in cases], gamma=0.9)
    for step in rollout:
        policy.observe(step.info)
        assert (step.actions[~step.live] == STAY).all()  # a finished world only stays
        for b in np.flatnonzero(~step.live):
            np.testing.assert_array_equal(env.pos[b], frozen[b])  # ... and nothing in it moves
        live = step.actions[step.live]
        counts += [(live < NUM_MOVES).sum(), (live == STAY).sum(), (live == COMM).sum()]
        for b in np.flatnonzero(step.live & (step.terminated | step.truncated)):
            finished_at[b], frozen[b] = step.t + 1, env.pos[b].copy()
    assert len(set(finished_at.values())) > 1, "the scenario should end its worlds at different steps"
    assert rollout.steps == max(finished_at.values())
    np.testing.assert_array_equal(rollout.counts, counts)
    assert sum(rollout.shares.values()) == pytest.approx(1.0)
    assert [m["map"] for m in rollout.per_map] == [c.name for c in cases]
    for b, m in enumerate(rollout.per_map):
        assert set(m) == {"map", *PER_MAP_FIELDS}
        assert m["n_steps"] == finished_at[b] and m["success"]
    np.testing.assert_array_equal(rollout.steps_to_target(), [finished_at[b] for b in range(3)])


def test_the_return_is_the_discounted_sum_of_each_agents_rewards_until_its_world_ends():
    cases = load_testset(limit=2)
    gamma = 0.95
    policy = Baseline("frontier", seed=0)
    env = _env(cases)
    policy.reset(env)
    rollout = Rollout(env, lambda obs, _t: policy.act(obs), gamma=gamma).run()
    # the same episodes by hand: the env stepped directly, rewards summed while the world runs
    env2 = _env(cases)
    policy2 = Baseline("frontier", seed=0)
    policy2.reset(env2)
    obs, done = env2.obs(), np.zeros(2, dtype=bool)
    total, t = np.zeros((2, CFG.num_agents)), 0
    while not done.all():
        obs, reward, term, trunc, _ = env2.step(np.where(done[:, None], STAY, policy2.act(obs)))
        total += np.where(done[:, None], 0.0, gamma**t * reward)
        done |= term | trunc
        t += 1
    np.testing.assert_allclose(rollout.discounted, total)
    assert rollout.mean_return() == pytest.approx(total.mean())


def test_unreached_targets_count_the_horizon_and_autoreset_envs_are_refused():
    cases = load_testset(limit=2)
    env = _env(cases, CFG.replace(horizon=5))
    rollout = Rollout(env, lambda obs, _t: np.full((2, CFG.num_agents), STAY)).run()
    assert rollout.steps == 5 and all(not m["success"] for m in rollout.per_map)
    np.testing.assert_array_equal(rollout.steps_to_target(), [5.0, 5.0])
    with pytest.raises(ValueError, match="not given gamma"):
        rollout.mean_return()
    with pytest.raises(ValueError, match="autoreset=False"):
        Rollout(BatchEnv(CFG, 1, autoreset=True), lambda obs, _t: None)
    np.testing.assert_array_equal(action_counts(np.array([[0, 7, 8], [9, 9, 3]])), [3, 1, 2])


def _record(n_steps, success, comm_events=1, ig=10):
    return {"map": "m", "n_steps": n_steps, "success": success, "jaccard": 0.5, "ig": ig, "collisions": 0,
            "comm_events": comm_events, "coverage": 0.9 if success else 0.5}


def test_summary_counts_failures_at_the_horizon_and_ig_over_maps_with_comm():
    per_map = [_record(100, True), _record(300, False), _record(200, True, comm_events=0, ig=0)]
    s = summarize(per_map, horizon=1000)
    assert s["n_steps"]["per_map"] == [100, 1000, 200]  # the failure is censored at the horizon
    assert s["n_steps"]["mean"] == pytest.approx(1300 / 3)
    assert s["n_steps_successful"] == {"mean": 150.0, "std": pytest.approx(np.std([100, 200], ddof=1)), "count": 2}
    assert s["robustness"] == pytest.approx(2 / 3)
    assert s["ig"]["maps_with_comm"] == 2 and s["ig"]["mean"] == 10.0  # the map without a cluster is left out
    one = summarize([_record(100, True)], horizon=1000)
    assert one["n_steps"]["std"] == 0.0 and summarize([_record(5, False, comm_events=0)], 50)["ig"]["mean"] is None


def test_markdown_table_has_a_row_per_result_and_dashes_for_missing_values():
    per_map = [_record(100, True, comm_events=0, ig=0), _record(120, True, comm_events=0, ig=0)]
    result = {"policy": "p", **summarize(per_map, 1000)}
    lines = table([result, result], labels=["first", "second"], markdown=True).split("\n")
    assert lines[0].startswith("| policy | n_steps mean") and lines[0].endswith("| robustness |")
    assert len(lines) == 4 and lines[1].count("---") == 8
    cells = [c.strip() for c in lines[2].strip("|").split("|")]
    assert cells == ["first", "110.0", "14.1", "0.50", "0.00", "–", "–", "1.00"]


def _pgm_p2(path, pixels):
    h, w = pixels.shape
    path.write_text(f"P2\n# a comment\n{w} {h}\n255\n" + "\n".join(" ".join(map(str, row)) for row in pixels))


def test_p2_pgm_and_negate_read_as_map_server_does(tmp_path):
    pixels = np.full((6, 8), 254)  # free in map_server's trinary reading
    pixels[0, :] = 0  # the top image row: occupied
    pixels[5, 7] = 205  # map_server's unknown: read as occupied
    _pgm_p2(tmp_path / "m.pgm", pixels)
    (tmp_path / "m.yaml").write_text("image: m.pgm\nresolution: 0.5\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
                                     "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    grid = read_map_yaml(tmp_path / "m.yaml").grid
    assert grid.shape == (6, 8)
    assert (grid[5] == 1).all() and (grid[:5, :7] == 0).all()  # image row 0 is the map's top (y grows up)
    assert grid[0, 7] == 1
    # negate: 1 reads dark pixels as free: the inverted image gives the same map
    _pgm_p2(tmp_path / "n.pgm", 255 - pixels)
    (tmp_path / "n.yaml").write_text("image: n.pgm\nresolution: 0.5\norigin: [0.0, 0.0, 0.0]\nnegate: 1\n")
    np.testing.assert_array_equal(read_map_yaml(tmp_path / "n.yaml").grid, grid)
    (tmp_path / "bad.yaml").write_text("image: m.pgm\nresolution: 0.5\norigin: [0.0, 0.0, 0.0]\nnegate: 2\n")
    with pytest.raises(MapFileError, match="negate must be 0 or 1"):
        read_map_yaml(tmp_path / "bad.yaml")


def test_the_simulator_takes_a_map_file_with_the_starts_eval_gives_its_first_map(tmp_path):
    from dmarl_sim.sim_node import choose_world
    from dmarl_sim.testmaps import load_map_dir

    grid = generate_map(np.random.default_rng(3), 30, 0.2)
    write_map_yaml(tmp_path / "maps" / "a.yaml", grid, 0.5, origin=(2.0, -1.0, 0.0))
    case, origin = choose_world(EnvConfig(), 0, str(tmp_path / "maps" / "a.yaml"), -1, seed=4)
    np.testing.assert_array_equal(case.grid, grid)
    assert origin == (2.0, -1.0)
    (first,) = load_map_dir(tmp_path / "maps", 4, EnvConfig(), seed=4)
    np.testing.assert_array_equal(case.starts, first.starts)  # the deployed run starts where `dmarl eval` does
    # the same map drawn at 0.05 m (10 x 10 pixels a cell) is resampled back to the policy's 0.5 m cells
    write_map_yaml(tmp_path / "fine.yaml", np.kron(grid, np.ones((10, 10), np.int8)), 0.05)
    fine, _ = choose_world(EnvConfig(), 0, str(tmp_path / "fine.yaml"), -1, seed=4)
    np.testing.assert_array_equal(fine.grid, grid)
    write_map_yaml(tmp_path / "coarse.yaml", grid, 0.6)
    with pytest.raises(MapFileError, match="cannot be resampled to 0.5 m cells"):
        choose_world(EnvConfig(), 0, str(tmp_path / "coarse.yaml"), -1, seed=0)
    with pytest.raises(ValueError, match="either map or map_seed"):
        choose_world(EnvConfig(), 0, str(tmp_path / "fine.yaml"), 3, seed=0)


def test_results_regenerate_from_a_models_folder(tmp_path):
    from dmarl_tools.results import make_results

    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "results.md").write_text("old\n<!-- frontier:begin -->kept section<!-- frontier:end -->\n")
    out = make_results(tmp_path / "models", docs, maps=1, baselines=("minpos",))
    text = out.read_text()
    assert "## Table I on our 1 test maps" in text and "| baseline, minpos |" in text
    for name in ("dense", "clustered", "rooms"):
        assert f"## Map family `{name}`" in text
    assert "<!-- frontier:begin -->kept section<!-- frontier:end -->" in text  # its own run: kept
    data = json.loads((docs / "results.json").read_text())
    assert len(data["test"]["minpos"]["per_map"]) == 1 and "coverage_curves" not in data["test"]["minpos"]
    assert sorted(data["families"]) == ["clustered", "dense", "rooms"]


def test_the_frontier_section_regenerates_in_place_from_a_frontier_model(tmp_path):
    from dmarl_tools.results import FRONTIER_BEGIN, FRONTIER_END, frontier_report
    from dmarl_train.train_config import FrontierConfig, HappoConfig, PolicyConfig, RunConfig, TrainConfig
    from dmarl_train.train_frontier import train_frontier

    models, docs = tmp_path / "models", tmp_path / "docs"
    tc = TrainConfig(env=EnvConfig(grid_size=16, horizon=20),
                     policy=PolicyConfig(action_space='frontier', hidden=16),
                     frontier=FrontierConfig(imitation_iterations=1),
                     run=RunConfig(total_steps=2 * 2 * 20, num_worlds=2, eval_interval=10, eval_maps=1, eval_horizon=20,
                                   checkpoint_interval=10, out=str(models / 'tiny_frontier'),
                                   log_tensorboard=False, threads=1),
                     happo=HappoConfig(epochs=1))
    train_frontier(tc, log=lambda *_: None)
    docs.mkdir()
    (docs / "results.md").write_text(f"# Results\n\nthe study\n\n{FRONTIER_BEGIN}\nold\n{FRONTIER_END}\n\ntail\n")
    out = frontier_report(models, docs, maps=1, transfer_settings=((2, 24, 30, 1),), horizon=30, paired_maps=2)
    text = out.read_text()
    assert text.startswith("# Results\n\nthe study\n\n") and text.endswith("\n\ntail\n")  # the rest is kept
    section = text.split(FRONTIER_BEGIN, 1)[1].split(FRONTIER_END, 1)[0]
    assert "old" not in section and "### The 1 test maps (4 agents, 50 x 50, horizon 30)" in section
    assert "### 2 agents, 24 x 24, horizon 30, 1 maps" in section and "| `tiny_frontier` |" in section
    data = json.loads((docs / "results_frontier.json").read_text())
    assert {"tiny_frontier", "minpos", "minpos-gain", "frontier"} <= set(data["test"])
    assert sorted(data["families"]) == ["clustered", "dense", "rooms"]
    assert data["test_comm_masked"]["tiny_frontier"]["action_shares"]["comm"] == 0  # the ablation masks comm
    paired = data["paired_with_minpos_gain"]["tiny_frontier"]
    assert paired["maps"] == ["paired_00", "paired_01"] and paired["reference"]["policy"] == "minpos-gain"
    assert "### Paired with minpos-gain on 2 maps" in section
