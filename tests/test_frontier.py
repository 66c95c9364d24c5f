"""Learned frontier selection: the batched BFS, the planner, the candidate set, the network's symmetry, any team
and map size, and a real (tiny) training run with its checkpoint."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from dmarl_agent.checkpoint import CheckpointError
from dmarl_agent.frontier import (
    CANDIDATE_FEATURES,
    MAX_CANDIDATES,
    PREFERENCE_GAIN,
    PREFERENCE_NAMES,
    PREFERENCE_SIZE,
    TILE_CANDIDATES,
    UTILITY_SLOT,
    FrontierActor,
    FrontierMemory,
    candidates,
    choice_mask,
    first_steps,
)
from dmarl_agent.frontier_layout import CONTEXT_FEATURES, NUM_CHOICES, CandidateRules
from dmarl_agent.frontier_scan import wavefront
from dmarl_agent.policy import Draws, FrontierPolicy, FrontierView, load_policy
from dmarl_core.actions import ACTION_DELTAS
from dmarl_core.cells import AGENT_IN_RANGE, FREE, OCCUPIED, UNKNOWN
from dmarl_core.config import EnvConfig
from dmarl_sim.baselines import GAIN_WEIGHT, GridGraph
from dmarl_sim.batch_env import BatchEnv
from dmarl_sim.evaluation import evaluate
from dmarl_sim.testmaps import eval_set_maps
from dmarl_train.es import es_fitness
from dmarl_train.teacher import Teacher, TeacherPolicy
from dmarl_train.train_config import EsConfig, FrontierConfig, HappoConfig, PolicyConfig, RunConfig, TrainConfig
from dmarl_train.train_frontier import train_frontier as train
from dmarl_train.workers import LocalPool


def random_maps(seed: int, count: int, size: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.where(rng.random((count, size, size)) < 0.3, OCCUPIED, FREE).astype(np.int8)


def test_stacked_wavefront_equals_the_baselines_bfs():
    grids = random_maps(0, 5, 23)
    sources = np.zeros(grids.shape, dtype=bool)
    sources[np.arange(5), [3, 10, 0, 22, 7], [4, 10, 0, 22, 15]] = True
    dist = wavefront(grids == FREE, sources)
    graph = GridGraph(23, 23)
    for m in range(5):
        src = np.flatnonzero(sources[m].ravel())
        ref, _ = graph.distances(grids[m], src)
        np.testing.assert_array_equal(dist[m].ravel(), ref[0].astype(np.float32))


def test_the_planners_first_move_is_one_step_nearer_the_target():
    grids = random_maps(1, 40, 20)
    rng = np.random.default_rng(2)
    free = grids == FREE
    pos = np.array([np.argwhere(f)[rng.integers(f.sum())] for f in free])
    src = np.zeros_like(free)
    src[np.arange(40), pos[:, 0], pos[:, 1]] = True
    dist = wavefront(free, src)
    reach = [np.argwhere(np.isfinite(d) & (d >= 1)) for d in dist]
    rows = [m for m in range(40) if len(reach[m])]
    target = np.array([reach[m][rng.integers(len(reach[m]))] for m in rows])
    rows = np.array(rows)
    target_dist = dist[rows, target[:, 0], target[:, 1]]
    moves = first_steps(free[rows], np.zeros_like(free[rows]), pos[rows], target, target_dist)
    nxt = pos[rows] + ACTION_DELTAS[moves]
    graph = GridGraph(20, 20)
    for i, m in enumerate(rows):
        assert free[m, nxt[i, 0], nxt[i, 1]]
        d_from_next, _ = graph.distances(grids[m], np.array([nxt[i, 0] * 20 + nxt[i, 1]]))
        d_from_here = dist[m, target[i, 0], target[i, 1]]
        assert d_from_next[0, target[i, 0] * 20 + target[i, 1]] == d_from_here - 1


def test_candidates_are_reachable_frontier_cells_and_minpos_avoids_a_teammates_target():
    grid = np.full((1, 20, 20), UNKNOWN, dtype=np.int8)
    grid[0, 5:15, 2:18] = FREE  # a known corridor; frontiers on its rim
    trans = np.zeros_like(grid)
    me, mate = (10, 4), (10, 15)
    trans[0, me[0], me[1]] = trans[0, mate[0], mate[1]] = AGENT_IN_RANGE
    memory = FrontierMemory(1, 20, 20)
    c = candidates(grid, trans, np.array([me]), memory, np.array([True]), comm_cells=20.0)
    cells = c.cells[0][c.valid[0]].numpy()
    assert len(cells) > 2
    for y, x in cells:
        assert grid[0, y, x] == FREE and (grid[0, y - 1:y + 2, x - 1:x + 2] == UNKNOWN).any()
    tiles = c.cells[0, :TILE_CANDIDATES][c.valid[0, :TILE_CANDIDATES]].numpy()
    d = c.dist[0, tiles[:, 0], tiles[:, 1]]
    assert (np.diff(d) >= 0).all(), "tile candidates are ordered nearest first"
    assert bool(c.valid[0, UTILITY_SLOT]) and c.features[0, UTILITY_SLOT, -1] == 1.0
    chosen = cells[c.minpos_choice[0]]
    mine = np.abs(chosen - np.array(me)).max()
    theirs = np.abs(chosen - np.array(mate)).max()
    assert mine <= theirs, "MinPos's pick is a target no visible teammate is closer to"
    assert memory.sighted[0, mate[0], mate[1]] == 0 and memory.sighted[0, me[0], me[1]] < 0
    mask = choice_mask(c, np.array([True]))
    assert mask.shape == (1, NUM_CHOICES) and bool(mask[0, -1]) and bool(mask[0, -2])


def test_the_utility_slot_is_the_minpos_gain_rule_over_every_frontier_cell():
    maps = random_maps(3, 4, 18)
    known = np.random.default_rng(4).random(maps.shape) < 0.6
    grid = np.where(known, maps, UNKNOWN).astype(np.int8)
    grid[:, 9, 9] = FREE
    unknown = grid == UNKNOWN
    c = candidates(grid, np.zeros_like(grid), np.full((4, 2), 9), FrontierMemory(4, 18, 18), np.zeros(4, bool), 10.0)
    graph = GridGraph(18, 18)
    for m in range(4):
        d, _ = graph.distances(grid[m], np.array([9 * 18 + 9]))
        best, best_key = None, np.inf
        for y, x in np.ndindex(18, 18):  # row-major: the first of equal keys is the lowest index
            frontier = grid[m, y, x] == FREE and unknown[m, max(0, y - 1):y + 2, max(0, x - 1):x + 2].any()
            if not frontier or (y, x) == (9, 9) or not np.isfinite(d[0, y * 18 + x]):
                continue
            window = unknown[m, max(0, y - 2):y + 3, max(0, x - 2):x + 3].sum()
            key = d[0, y * 18 + x] - GAIN_WEIGHT * window
            if key < best_key:
                best, best_key = (y, x), key
        assert bool(c.valid[m, UTILITY_SLOT]) == (best is not None)
        if best is not None:
            assert tuple(c.cells[m, UTILITY_SLOT].tolist()) == best
            np.testing.assert_array_equal(c.dist[m].ravel(), d[0].astype(np.float32))


def test_actor_is_equivariant_to_the_order_of_candidates():
    torch.manual_seed(0)
    actor = FrontierActor(32).eval()
    feats = torch.randn(3, MAX_CANDIDATES, CANDIDATE_FEATURES)
    context = torch.randn(3, CONTEXT_FEATURES)
    mask = torch.ones(3, NUM_CHOICES, dtype=torch.bool)
    mask[1, 5:MAX_CANDIDATES] = False
    perm = torch.randperm(MAX_CANDIDATES)
    full = torch.cat([perm, torch.arange(MAX_CANDIDATES, NUM_CHOICES)])
    with torch.no_grad():
        a = actor(feats, context, mask)
        b = actor(feats[:, perm], context, mask[:, full])
    np.testing.assert_allclose(a[:, full][mask[:, full]], b[mask[:, full]], rtol=1e-4, atol=1e-5)


def test_the_preference_term_adds_to_the_logits_per_row():
    torch.manual_seed(0)
    actor = FrontierActor(16).eval()
    with torch.no_grad():
        actor.preference.copy_(torch.linspace(-1, 1, PREFERENCE_SIZE))
    feats, context = torch.rand(3, MAX_CANDIDATES, CANDIDATE_FEATURES), torch.randn(3, CONTEXT_FEATURES)
    mask = torch.ones(3, NUM_CHOICES, dtype=torch.bool)
    rows = actor.preference.detach().expand(3, -1).clone()
    rows[1, 2] += 4.0  # row 1 weighs feature 2 (the unknown share of a target's window) 4 more
    with torch.no_grad():
        own, given = actor(feats, context, mask), actor(feats, context, mask, rows)
    np.testing.assert_allclose(given[[0, 2]], own[[0, 2]], rtol=1e-6)
    np.testing.assert_allclose(given[1, :MAX_CANDIDATES] - own[1, :MAX_CANDIDATES],
                               4.0 * PREFERENCE_GAIN * feats[1, :, 2], atol=1e-5)
    np.testing.assert_allclose(given[1, MAX_CANDIDATES:], own[1, MAX_CANDIDATES:], rtol=1e-6)


def test_es_members_see_the_same_maps_and_luck_so_only_behaviour_differs():
    cfg = EnvConfig(num_agents=3, grid_size=24, horizon=60)
    cases = eval_set_maps("rect", 2, cfg)
    actor = FrontierActor(16).eval()
    theta = actor.preference.detach()
    other = theta.clone()
    other[CANDIDATE_FEATURES] = 50.0  # a member that always stays
    tc = TrainConfig(env=cfg, policy=PolicyConfig(action_space="frontier", hidden=16), happo=HappoConfig(gamma=0.95),
                     run=RunConfig(shard_worlds=len(cases)))
    fitness, steps = es_fitness(LocalPool(), tc, cfg, actor, torch.stack([theta, theta, other]), cases,
                                torch.Generator().manual_seed(0))
    assert fitness[0] == fitness[1] and steps[0] == steps[1]
    assert steps[2] == 60 and fitness[2] < fitness[0]  # staying never reaches the target and earns r_rep


@pytest.mark.parametrize("agents,size", [(2, 24), (6, 40)])
def test_one_actor_runs_any_team_and_map_size(agents, size):
    cfg = EnvConfig(num_agents=agents, grid_size=size, horizon=30)
    result = evaluate(FrontierPolicy(FrontierActor(16), cfg, mode="sample", seed=1), cfg,
                      eval_set_maps("rect", 2, cfg))
    # the team explores past what it saw at the start (the coverage of step 0)
    assert len(result["per_map"]) == 2
    assert all(m["coverage"] > c[0] for m, c in zip(result["per_map"], result["coverage_curves"]))
    teacher = evaluate(TeacherPolicy(Teacher(), cfg, FrontierActor(16)), cfg,
                       eval_set_maps("rect", 2, cfg))
    assert all(m["coverage"] > result["per_map"][i]["coverage"] * 0.5 for i, m in enumerate(teacher["per_map"]))


def test_a_tiny_frontier_training_run_writes_a_model_any_team_can_load(tmp_path):
    out = tmp_path / "frontier"
    tc = TrainConfig(env=EnvConfig(grid_size=16, horizon=40),
                     policy=PolicyConfig(action_space='frontier', hidden=16),
                     frontier=FrontierConfig(team_sizes=(2, 3), imitation_iterations=1),
                     run=RunConfig(total_steps=3 * 4 * 40, num_worlds=4, eval_interval=3, eval_maps=1, eval_horizon=40,
                                   checkpoint_interval=1, out=str(out), log_tensorboard=False,
                                   threads=1),
                     happo=HappoConfig(epochs=1))
    train(tc, log=lambda *_: None)
    meta = json.loads((out / "config.json").read_text())
    assert meta["action_space"] == "frontier" and meta["train"]["iterations"] == 3
    rows = (out / "logs" / "metrics.csv").read_text().splitlines()
    header = rows[0].split(",")
    imitating = [r.split(",")[header.index("charts/imitating")] for r in rows[1:]]
    assert imitating == ["True", "False", "False"]
    for n in (2, 5):  # teams it did and did not train with
        policy = load_policy(out, EnvConfig(grid_size=20, num_agents=n))
        assert isinstance(policy, FrontierPolicy) and policy.cfg.num_agents == n
    assert load_policy(out, EnvConfig(comm_range=3.0)).cfg.comm_cells == 6.0  # any r_c
    with pytest.raises(CheckpointError, match="detection_range=1.0, the environment has 1.5: its candidates'"):
        load_policy(out, EnvConfig(detection_range=1.5))
    warm = json.loads((out / "warm_start" / "config.json").read_text())  # kept beside the final weights
    assert warm["train"]["iterations"] == 1 and warm["stage"] == "the imitation warm start"
    assert isinstance(load_policy(out / "warm_start"), FrontierPolicy) and warm["files"] != meta["files"]
    with pytest.raises(ValueError, match="team_sizes"):
        train(tc.updated(team_sizes=(2, 4), resume=True, total_steps=4 * 4 * 40))
    older = tmp_path / "older"  # a model from before the utility slot: 16 candidates of 10 features
    older.mkdir()
    for f in out.iterdir():
        if f.is_file():
            (older / f.name).write_bytes(f.read_bytes())
    shutil.copytree(out / meta["weights_dir"], older / meta["weights_dir"])
    meta["layout"] = {"kind": "frontier", "block": 5, "candidates": 16}
    (older / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="16 candidates with 10 features.*retrain"):
        load_policy(older)
    meta["layout"] = {"kind": "frontier", "block": 5, "candidates": 17, "features": 11, "context": 12}
    (older / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="layout.context is 12; this version reads 18 context features"):
        load_policy(older)
    del meta["layout"]["context"]  # a model from before the arrival input: refused, not read in part
    (older / "config.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="layout.context is None; this version reads 18.*retrain"):
        load_policy(older)


def test_an_es_run_learns_the_preference_and_resumes_to_the_same_weights(tmp_path):
    def config(out, total_iterations: int, resume: bool = False) -> TrainConfig:
        return TrainConfig(env=EnvConfig(grid_size=16, horizon=30),
                           policy=PolicyConfig(action_space='frontier', hidden=16),
                           frontier=FrontierConfig(team_sizes=(2, 3), imitation_iterations=1, frontier_learner='es'),
                           es=EsConfig(pairs=2),
                           run=RunConfig(total_steps=2 * 30 + (total_iterations - 1) * 2 * 2 * 2 * 30, num_worlds=2,
                                         eval_interval=10, eval_maps=1, eval_horizon=30,
                                         checkpoint_interval=1, out=str(out),
                                         log_tensorboard=False, threads=1, eval_at_end=False,
                                         resume=resume),
                           happo=HappoConfig(epochs=1))

    train(config(tmp_path / "whole", 3), log=lambda *_: None)
    train(config(tmp_path / "parts", 2), log=lambda *_: None)
    train(config(tmp_path / "parts", 3, resume=True), log=lambda *_: None)
    whole, parts = (load_policy(tmp_path / name).actor.preference.detach() for name in ("whole", "parts"))
    assert torch.count_nonzero(whole) > 0
    torch.testing.assert_close(whole, parts, rtol=0, atol=0)
    rows = (tmp_path / "whole" / "logs" / "metrics.csv").read_text().splitlines()
    assert "charts/es_return_mean" in rows[0] and len(rows) == 4


def test_es_moves_only_the_coordinates_it_searches(tmp_path):
    def config(out, iterations: int, search: tuple[str, ...] = ("is_utility_pick", "comm")) -> TrainConfig:
        return TrainConfig(env=EnvConfig(grid_size=16, horizon=30),
                           policy=PolicyConfig(action_space='frontier', hidden=16),
                           frontier=FrontierConfig(team_sizes=(2,), imitation_iterations=1, frontier_learner='es'),
                           es=EsConfig(pairs=2, sigma=1.0, search=search),
                           run=RunConfig(total_steps=2 * 30 + (iterations - 1) * 2 * 2 * 2 * 30, num_worlds=2,
                                         eval_interval=10, eval_maps=1, eval_horizon=30,
                                         checkpoint_interval=1, out=str(out),
                                         log_tensorboard=False, threads=1,
                                         eval_at_end=False),
                           happo=HappoConfig(epochs=1))

    train(config(tmp_path / "warm", 1), log=lambda *_: None)
    train(config(tmp_path / "es", 3), log=lambda *_: None)
    warm, es = (load_policy(tmp_path / name).actor.preference.detach() for name in ("warm", "es"))
    moved = (warm != es).nonzero().flatten().tolist()
    assert moved and set(moved) <= {PREFERENCE_NAMES.index("is_utility_pick"), PREFERENCE_NAMES.index("comm")}
    with pytest.raises(ValueError, match="unknown coordinate.*nearst"):
        config(tmp_path / "bad", 2, ("is_nearest", "nearst")).validate()


def test_eval_runs_baselines_at_any_team_map_size_and_family_and_names_a_misfit(tmp_path, capsys):
    from dmarl_tools.cli import main

    out = tmp_path / "minpos.json"
    assert main(["eval", "--policy", "minpos", "--agents", "3", "--grid-size", "24", "--family", "rooms",
                 "--maps", "2", "--horizon", "60", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["maps"] == ["rooms_00", "rooms_01"] and result["horizon"] == 60
    assert {"n_steps", "jaccard", "ig", "robustness", "per_map", "coverage_curves"} <= set(result)
    assert all(len(c) <= 61 for c in result["coverage_curves"])
    model = Path(__file__).resolve().parents[1] / "models" / "case4"
    assert main(["eval", "--policy", str(model), "--agents", "2", "--maps", "1"]) == 2
    assert "trained with num_agents=4, the environment has 2" in capsys.readouterr().err
    assert main(["eval", "--policy", "minpos", "--maps-dir", str(tmp_path), "--grid-size", "30"]) == 2


def test_a_held_target_lasts_at_most_hold_steps_and_the_deployed_brain_takes_the_same_steps():
    from dmarl_agent.agent_node import AgentBrain

    cfg = EnvConfig(num_agents=1, grid_size=30, horizon=80)
    case = eval_set_maps("rect", 1, cfg)[0]
    policy = FrontierPolicy(FrontierActor(16), cfg, mode="greedy", rules=CandidateRules(hold_steps=4))
    env = BatchEnv(cfg, 1, autoreset=False)
    obs = env.reset(maps=[case.grid], starts=[case.starts])
    policy.reset(env)
    brain = AgentBrain(FrontierPolicy(policy.actor, cfg, mode="greedy", rules=CandidateRules(hold_steps=4)), 0)
    held, ages = [], []
    for _ in range(cfg.horizon):
        maps = obs.maps[0, 0]
        brain.observe(maps[0], maps[2], tuple(obs.position[0, 0]))
        brain.note_position()
        one = brain.decide()
        actions = policy.act(obs)
        assert one == actions[0, 0], "the deployed brain decides as evaluation does"
        held.append(policy.memory.target_age[0] > 1 and policy.memory.target[0, 0] >= 0)
        ages.append(int(policy.memory.target_age[0]))
        obs, _, term, trunc, _ = env.step(actions)
        if term[0] or trunc[0]:
            break
    assert any(held), "no target was ever kept for a second step"
    assert max(ages) <= 4, "a target is chosen anew after hold_steps steps at the latest"
    with pytest.raises(ValueError, match="--hold-steps needs --action-space frontier"):
        TrainConfig(frontier=FrontierConfig(hold_steps=4)).validate()


@pytest.mark.parametrize("kl_coef,shared_draws", [(0.0, False), (0.5, True)])
def test_happo_over_held_targets_with_the_team_critic_trains_resumes_and_keeps_its_hold(tmp_path, kl_coef,
                                                                                        shared_draws):
    """... and, anchored to its warm start, resumes with the same anchor (read back from warm_start/)."""
    def config(out, iterations: int, resume: bool = False) -> TrainConfig:
        return TrainConfig(env=EnvConfig(grid_size=16, horizon=40),
                           policy=PolicyConfig(action_space='frontier', critic='team', hidden=16),
                           frontier=FrontierConfig(team_sizes=(2, 3), grid_sizes=(16, 20), imitation_iterations=1,
                                                   hold_steps=3, shared_draws=shared_draws),
                           run=RunConfig(total_steps=iterations * 4 * 40, num_worlds=4, eval_interval=10, eval_maps=1,
                                         eval_horizon=40, checkpoint_interval=1,
                                         out=str(out), log_tensorboard=False, threads=1,
                                         eval_at_end=False, resume=resume),
                           happo=HappoConfig(epochs=1, kl_coef=kl_coef))

    train(config(tmp_path / "whole", 4), log=lambda *_: None)
    train(config(tmp_path / "parts", 2), log=lambda *_: None)
    train(config(tmp_path / "parts", 4, resume=True), log=lambda *_: None)
    meta = json.loads((tmp_path / "whole" / "config.json").read_text())
    assert meta["hold_steps"] == 3 and meta["critic"] == "team" and meta["train"]["iterations"] == 4
    assert meta["files"] == json.loads((tmp_path / "parts" / "config.json").read_text())["files"]  # bit for bit
    rows = (tmp_path / "whole" / "logs" / "metrics.csv").read_text().splitlines()
    assert "losses/policy" in rows[0] and len(rows) == 5
    assert ("losses/anchor_kl" in rows[0]) == (kl_coef > 0)
    assert load_policy(tmp_path / "whole").rules.hold_steps == 3  # the team critic loads with it (never deployed)
    with pytest.raises(ValueError, match="--critic must be"):
        TrainConfig(policy=PolicyConfig(action_space="frontier", critic="global")).validate()


def test_the_warm_start_teacher_communicates_on_its_own_period():
    """Two agents within r_c on an empty map: at clock 5 the teacher with period 5 chooses comm for both, the
    default teacher (period 10) does not; at clock 10 both do. A period that the clock phases cannot follow is
    named."""
    from dmarl_core.actions import COMM

    cfg = EnvConfig(grid_size=20, num_agents=2)
    env = BatchEnv(cfg, 1, autoreset=False)
    obs = env.reset(maps=[np.zeros((20, 20), np.int8)], starts=[np.array([[10, 5], [10, 9]])])
    chose = {}
    for clock, period in ((5, 5), (5, 10), (10, 5), (10, 10)):
        memory = FrontierMemory(2, 20, 20)
        memory.t[:] = clock
        d = Teacher(comm_period=period).act(FrontierActor(16), memory, FrontierView.of_batch(obs),
                                            Draws(None, np.zeros(2)), cfg.comm_cells)
        chose[clock, period] = (d.actions == COMM).tolist()
    assert chose == {(5, 5): [True, True], (5, 10): [False, False], (10, 5): [True, True], (10, 10): [True, True]}
    with pytest.raises(ValueError, match="--teacher-comm-period must be 0 \\(on arrival\\) or divide 10"):
        TrainConfig(policy=PolicyConfig(action_space="frontier"),
                    frontier=FrontierConfig(teacher_comm_period=4)).validate()


def test_the_utility_teacher_takes_the_utility_candidate_and_a_wrong_teacher_is_named():
    cfg = EnvConfig(grid_size=20, num_agents=2)
    env = BatchEnv(cfg, 1, autoreset=False)
    obs = env.reset(maps=[random_maps(5, 1, 20)[0]], starts=[np.array([[3, 3], [16, 16]])])
    for target, expected in (("utility", lambda d: np.full(2, UTILITY_SLOT)), ("minpos", lambda d:
                                                                                 d.candidates.minpos_choice)):
        memory = FrontierMemory(2, 20, 20)
        memory.t[:] = 1  # not a comm phase
        d = Teacher(target).act(FrontierActor(16), memory, FrontierView.of_batch(obs), Draws(None, np.zeros(2)),
                                cfg.comm_cells)
        assert d.candidates.valid[:, UTILITY_SLOT].all()
        assert (d.candidates.minpos_choice != UTILITY_SLOT).any(), "the two teachers differ here"
        np.testing.assert_array_equal(d.choices, expected(d))
    with pytest.raises(ValueError, match="--teacher-target must be one of minpos, utility"):
        TrainConfig(policy=PolicyConfig(action_space="frontier"),
                    frontier=FrontierConfig(teacher_target="nearest")).validate()
