"""Unit tests of the pieces every run relies on: features, GAE, the HAPPO correction factor, value normalisation,
the trainer's config and its generated command line, evaluation modes, baseline tie-breaks and oracles,
the lossy radio, and what the robot runtime imports."""

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from dmarl_agent.features import ObsLayout, actor_features
from dmarl_agent.policy import load_policy
from dmarl_core.actions import NUM_ACTIONS
from dmarl_core.cells import AGENT_IN_RANGE, FREE, OCCUPIED, UNKNOWN
from dmarl_core.config import EnvConfig
from dmarl_sim.baselines import Baseline
from dmarl_sim.batch_env import BatchEnv
from dmarl_sim.evaluation import evaluate
from dmarl_sim.testmaps import MapCase, load_testset
from dmarl_train.happo import ValueNorm, correction_factor, gae, happo_actor_updates, macro_gae
from dmarl_train.train_config import HappoConfig, PolicyConfig, RunConfig, TrainConfig
from dmarl_train.train_primitive import agent_samples, collect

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


def test_gae_matches_the_recursion_by_hand():
    gamma, lam = 0.9, 0.8
    r = torch.tensor([[[1.0]], [[2.0]], [[3.0]]])  # T = 3, B = 1, N = 1
    v = torch.tensor([[[0.5]], [[1.0]], [[1.5]], [[2.0]]])
    alive = torch.ones(3, 1, dtype=torch.bool)
    adv, ret = gae(r, alive, torch.zeros(3, 1, dtype=torch.bool), v, gamma, lam)
    d = [r[t, 0, 0] + gamma * v[t + 1, 0, 0] - v[t, 0, 0] for t in range(3)]  # truncated: bootstraps from V(s_3)
    a2 = d[2]
    a1 = d[1] + gamma * lam * a2
    a0 = d[0] + gamma * lam * a1
    np.testing.assert_allclose(adv[:, 0, 0], [a0, a1, a2], rtol=1e-6)
    np.testing.assert_allclose(ret, adv + v[:-1], rtol=1e-6)
    # a world that terminates at step 1 takes no value from beyond it
    term = torch.tensor([[False], [True], [False]])
    adv_t, _ = gae(r, alive, term, v, gamma, lam)
    assert adv_t[1, 0, 0] == pytest.approx(float(r[1, 0, 0] - v[1, 0, 0]))
    assert adv_t[0, 0, 0] == pytest.approx(float(d[0] + gamma * lam * adv_t[1, 0, 0]))


def test_macro_gae_runs_over_decisions_and_is_gae_when_every_step_is_one():
    gamma, lam = 0.9, 0.8
    r = torch.tensor([1.0, 2.0, 3.0, 4.0]).view(4, 1, 1)  # T = 4, B = 1, N = 1
    v = torch.tensor([0.5, 1.0, 1.5, 2.0, 2.5]).view(5, 1, 1)
    alive, never = torch.ones(4, 1, dtype=torch.bool), torch.zeros(4, 1, dtype=torch.bool)
    decided = torch.tensor([True, False, True, False]).view(4, 1, 1)  # one target held for 2 steps, then another
    adv = macro_gae(r, alive, never, v, decided, gamma, lam)[:, 0, 0]
    a2 = 3 + gamma * 4 + gamma**2 * 2.5 - 1.5  # bootstraps from V(s_4) two steps on
    a0 = 1 + gamma * 2 + gamma**2 * 1.5 - 0.5 + gamma**2 * lam * a2
    np.testing.assert_allclose(adv.tolist(), [a0, 0.0, a2, 0.0], rtol=1e-6)
    term = torch.tensor([False, True, False, False]).view(4, 1)  # the world ends at step 1: nothing after it
    assert macro_gae(r, alive, term, v, decided, gamma, lam)[0, 0, 0] == pytest.approx(1 + gamma * 2 - 0.5)
    rng = torch.Generator().manual_seed(0)  # with a decision every step it is gae, terminals included
    r = torch.rand(30, 3, 2, generator=rng)
    v = torch.rand(31, 3, 2, generator=rng)
    term = torch.zeros(30, 3, dtype=torch.bool)
    term[12, 0] = term[20, 2] = True
    alive = torch.ones(30, 3, dtype=torch.bool)
    alive[13:, 0] = alive[21:, 2] = False
    r = r * alive[..., None]
    every = torch.ones(30, 3, 2, dtype=torch.bool)
    live = alive[..., None].expand(-1, -1, 2)
    torch.testing.assert_close(macro_gae(r, alive, term, v, every, gamma, lam)[live],
                               gae(r, alive, term, v, gamma, lam)[0][live])


def test_correction_factor_is_the_clamped_product_of_the_updated_agents_ratios():
    old = torch.log(torch.tensor([0.5, 0.2, 0.1]))
    after_first = correction_factor(torch.ones(3), torch.log(torch.tensor([0.25, 0.4, 0.1])), old)
    np.testing.assert_allclose(after_first, [0.5, 2.0, 1.0], rtol=1e-6)
    after_second = correction_factor(after_first, torch.log(torch.tensor([1.0, 0.1, 0.1])), old)
    np.testing.assert_allclose(after_second, [1.0, 1.0, 1.0], rtol=1e-6)
    huge = correction_factor(torch.ones(1), torch.log(torch.tensor([1.0])), torch.log(torch.tensor([1e-6])))
    assert float(huge) == 10.0


def test_held_macro_action_samples_change_nothing_in_the_happo_update():
    from dmarl_agent.frontier import FrontierActor
    from dmarl_agent.frontier_layout import CANDIDATE_FEATURES, CONTEXT_FEATURES, MAX_CANDIDATES, NUM_CHOICES
    from dmarl_train.happo import AgentSamples

    g = torch.Generator().manual_seed(0)
    S, extra = 24, 16
    feats = torch.randn(S + extra, MAX_CANDIDATES, CANDIDATE_FEATURES, generator=g)
    context = torch.randn(S + extra, CONTEXT_FEATURES, generator=g)
    mask = torch.ones(S + extra, NUM_CHOICES, dtype=torch.bool)
    actions = torch.randint(0, NUM_CHOICES, (S + extra,), generator=g)
    adv = torch.randn(S + extra, generator=g)
    tc = TrainConfig(happo=HappoConfig(epochs=1, minibatches=1))
    weights = []
    for rows, chosen in ((slice(0, S), None), (slice(0, S + extra), torch.arange(S + extra) < S)):
        torch.manual_seed(0)
        actor = FrontierActor(16)
        with torch.no_grad():
            old = torch.log_softmax(actor(feats, context, mask), -1).gather(1, actions[:, None])[:, 0]
        optim = torch.optim.Adam(actor.parameters(), lr=1e-2)
        samples = AgentSamples((feats[rows], context[rows]), mask[rows], actions[rows], old[rows], adv[rows],
                               chosen)
        happo_actor_updates([actor], [optim], lambda k, s=samples: s, tc, np.array([0]))
        weights.append(torch.cat([p.detach().flatten() for p in actor.parameters()]))
    torch.testing.assert_close(weights[0], weights[1], rtol=1e-4, atol=1e-5)  # the held rows weigh nothing


def test_happo_update_carries_the_factor_only_when_policies_change():
    cfg = EnvConfig(grid_size=12, horizon=8, num_agents=2)
    layout = ObsLayout(crop_radius=2, coarse=3)
    from dmarl_agent.networks import Actor

    torch.manual_seed(0)
    actors = [Actor(layout, 12, 12, hidden=16) for _ in range(2)]
    tc = TrainConfig(env=cfg, run=RunConfig(num_worlds=2), happo=HappoConfig(epochs=2, minibatches=1),
                     policy=PolicyConfig(hidden=16))
    env = BatchEnv(cfg, 2, autoreset=False)
    grid = np.zeros((12, 12), np.int8)
    cases = [MapCase(f"m{i}", grid, np.array([[1, 1], [10, 10]])) for i in range(2)]
    rollout = collect(env, actors, layout, tc, cases, torch.Generator().manual_seed(0))
    adv = torch.randn_like(rollout.rewards)
    frozen = [torch.optim.SGD(a.parameters(), lr=0.0) for a in actors]
    stats = happo_actor_updates(actors, frozen, lambda k: agent_samples(rollout, adv, k, True), tc, np.array([1, 0]))
    assert stats["losses/factor_std"] == pytest.approx(0.0, abs=1e-6)  # unchanged policies: M stays 1
    moving = [torch.optim.Adam(a.parameters(), lr=1e-2) for a in actors]
    stats = happo_actor_updates(actors, moving, lambda k: agent_samples(rollout, adv, k, True), tc, np.array([1, 0]))
    assert stats["losses/factor_std"] > 1e-3


def test_value_norm_learns_the_targets_scale_and_inverts():
    vn = ValueNorm(2, beta=0.9)
    gen = torch.Generator().manual_seed(0)
    for _ in range(200):
        vn.update(torch.randn(64, 2, generator=gen) * torch.tensor([5.0, 0.5]) + torch.tensor([10.0, -3.0]))
    mean, std = vn.stats()
    np.testing.assert_allclose(mean, [10.0, -3.0], atol=0.6)
    np.testing.assert_allclose(std, [5.0, 0.5], rtol=0.2)
    x = torch.tensor([[12.0, -2.0]])
    np.testing.assert_allclose(vn.denormalize(vn.normalize(x)), x, rtol=1e-5)


@pytest.mark.parametrize("section,change,message", [
    ("happo", dict(lr=0.0), "--lr must be positive"), ("run", dict(num_worlds=0), "--num-worlds must be >= 1"),
    ("happo", dict(gamma=1.5), "gamma must be in"), ("policy", dict(layout="spiral"), "--layout must be one of"),
    ("happo", dict(ent_coef=-1.0), "--ent-coef must be >= 0"),
    ("policy", dict(action_space="grid"), "--action-space must be one of primitive, frontier"),
])
def test_train_config_validate_names_the_bad_field(section, change, message):
    tc = TrainConfig()
    with pytest.raises(ValueError, match=message):
        replace(tc, **{section: replace(getattr(tc, section), **change)}).validate()


def test_train_help_lists_every_field_once_with_its_default():
    r = subprocess.run([sys.executable, "-m", "dmarl_tools.cli", "train", "--help"], capture_output=True, text=True,
                       env={"COLUMNS": "400", "PATH": ""})
    assert r.returncode == 0, r.stderr
    entries: list[str] = []  # one per option: its flags line and the help lines under it
    for line in r.stdout.split("options:")[1].splitlines():
        if line.strip().startswith("-"):
            entries.append(line.strip())
        elif entries:
            entries[-1] += " " + line.strip()
    from dmarl_core.config import config_leaves
    from dmarl_tools.config_args import flag_name

    flags = [flag_name(TrainConfig, path) for path, *_ in config_leaves(TrainConfig)]
    assert len(flags) > 60 and {"--es-pairs", "--lr", "--es-lr", "--team-sizes", "--reward-case"} <= set(flags)
    for flag in flags:
        rows = [entry for entry in entries if entry.split()[0].rstrip(",") == flag]
        assert len(rows) == 1, (flag, rows)
        assert "(default: " in rows[0], rows[0]


def test_train_flags_reach_the_nested_env_config():
    from dmarl_tools.cli import build_parser
    from dmarl_tools.config_args import config_from_args

    args = build_parser().parse_args(["train", "--case", "2", "--comm-range", "3.5", "--num-agents", "3",
                                      "--obstacle-density", "0.3", "--r-col", "-5", "--lr", "0.001", "--no-masks"])
    tc = config_from_args(TrainConfig, args)
    assert (tc.env.reward_case, tc.env.comm_range, tc.env.num_agents, tc.env.obstacle_density) == (2, 3.5, 3, 0.3)
    assert tc.env.rewards.r_col == -5 and tc.happo.lr == 0.001 and tc.policy.masks is False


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
        mp = evaluate(Baseline(name), cfg, cases, record=None)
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


@pytest.mark.ros
def test_lossy_radio_drops_the_stated_share_of_received_maps():
    from rclpy.serialization import serialize_message
    from ros_agents import agent_node, close

    from dmarl_msgs_py.grid import grid_to_msg, stamp_of

    with pytest.raises(ValueError, match="--drop-rate must be in"):
        agent_node(0, drop_rate=1.5)
    node = agent_node(0, drop_rate=0.3)
    node.sim_step = 5  # the simulator is at step 5 (its status said so)
    lost = 0
    for rnd in range(3):  # the relay rounds of one step; each map arrives from 400 "senders"
        msg = serialize_message(grid_to_msg(np.zeros((50, 50), np.int8), 0.5, stamp_of(5, rnd)))
        for sender in range(400):
            node._on_map(sender, msg)
        lost += sum(grid is None for grid in node.inbox[(5, rnd)].values())
    assert 300 <= lost <= 420  # 30 % of 1200
    close(node)
    r = subprocess.run([sys.executable, "-m", "dmarl_tools.cli", "launch", "--policy", str(MODEL), "--drop-rate", "2"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and "--drop-rate must be in [0, 1), got 2.0" in r.stderr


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


def test_run_domains_keep_every_dds_port_below_the_ephemeral_range():
    """RTPS ports (the spec's defaults, as Fast DDS uses them): 7400 + 250 x domain + offsets up to 11 + 2 x the
    participant index. For every id the launcher claims, 50 participants on one host (a team of 48 robots, the
    simulator and the launcher) stay below 32768."""
    from dmarl_msgs_py import ros

    ephemeral_start = int(Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()[0])
    assert ephemeral_start >= 32768  # the machine's own range agrees with the one the ids were chosen for
    highest = max(7400 + 250 * d + 11 + 2 * 49 for d in ros.RUN_DOMAINS)
    assert highest < 32768 and 0 not in ros.RUN_DOMAINS


def test_a_domain_held_by_another_ros_tool_is_never_handed_out():
    """A process that holds an id with ROS 2's domain_coordinator, as launch_testing does: our claims skip it."""
    from dmarl_msgs_py import ros

    holder = subprocess.Popen([sys.executable, "-c", "import sys\nfrom domain_coordinator import domain_id\n"
                               "with domain_id() as d:\n    print(d, flush=True)\n    sys.stdin.read()"],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        held = int(holder.stdout.readline())
        claims = []
        try:
            while True:
                claims.append(ros.claim_run_domain(range(held, 101)))
        except RuntimeError as exc:
            assert "is held by a running launch or test" in str(exc)
        assert held not in [c.domain for c in claims]
        assert claims or held == 100  # every id above the held one could be claimed by this process
        for c in claims:
            c.release()
    finally:
        holder.stdin.close()
        holder.wait(timeout=10)
    with pytest.raises(ValueError, match="outside 1..100"):
        ros.claim_run_domain(range(150, 160))


def test_a_run_is_disturbed_by_anything_it_rejected_missed_or_lost():
    from dmarl_bringup.launch import disturbances

    clean = {"deployed": {"rejected": {}, "missing_actions": [], "absent_steps": {}, "stale_actions": 0,
                          "crowded_action_topics": {}}, "launch": {"died": {}}}
    agents = {k: {"agent": k, "rejected": {}} for k in range(4)}
    assert disturbances(clean, agents) == {}
    late = {**clean, "deployed": {**clean["deployed"], "missing_actions": [{"agent": 2, "step": 9}],
                                  "absent_steps": {"2": [[9, 9]]}}}
    assert disturbances(late, agents) == {"missing_actions": 1, "absent_steps": {"2": [[9, 9]]}}
    agents[1]["rejected"] = {"/agent_1/local_map: wrong size": 3}
    assert disturbances(clean, agents) == {"agents_rejected": {"1": {"/agent_1/local_map: wrong size": 3}}}
    agents[1]["rejected"], agents[2]["conflicting"] = {}, {"pose": 2}
    steered = {**clean, "deployed": {**clean["deployed"], "conflicting_actions": {"0": 1}}}
    assert disturbances(steered, agents) == {"conflicting_actions": {"0": 1}, "agents_conflicting": {"2": {"pose": 2}}}
    slow_radio = {**clean, "exchanges": {"timeouts": 2}}
    agents[2]["conflicting"] = {}
    assert disturbances(slow_radio, agents) == {"exchange_timeouts": 2}  # partners' maps merged late or never


def test_a_world_too_large_for_memory_is_refused_before_anything_is_allocated():
    from dmarl_core.config import ConfigError

    EnvConfig(grid_size=1000)  # the largest world: 10^6 cells
    with pytest.raises(ConfigError, match="grid_size must be at most 1000 .*got 100000"):
        EnvConfig(grid_size=100000)  # 10^10 cells: numpy would ask for 112 GiB for the observation buffer


def test_radio_links_round_trip_and_bad_ones_are_named():
    import pytest

    from dmarl_bringup.hosts import radio_ruleset, range_update
    from dmarl_msgs_py import topics

    assert topics.parse_links(topics.links_msg(7, [(0, 2), (1, 3)]), 4) == (7, [(0, 2), (1, 3)])
    assert topics.parse_links(topics.links_msg(0, []), 4) == (0, [])
    for bad in ([(2, 1)], [(0, 4)], [(0, 1), (0, 1)]):
        with pytest.raises(ValueError, match="bad links"):
            topics.parse_links(topics.links_msg(1, bad), 4)
    rules = radio_ruleset(["198.18.0.11", "198.18.0.12"], [])
    # user data (odd RTPS ports) from another robot out of range is dropped; discovery and the simulator pass
    assert "ip saddr @robots ip saddr != @in_range udp dport & 1 == 1 counter drop" in rules
    assert "elements = { 198.18.0.11, 198.18.0.12 }" in rules
    assert range_update([]) == "flush set inet dmarl_radio in_range\n"
    assert "add element inet dmarl_radio in_range { 198.18.0.12 }" in range_update(["198.18.0.12"])
