"""The HAPPO pieces: per-agent GAE (and over macro-actions), the correction factor, the sequential update with
held samples and with a KL anchor, value normalisation."""

from pathlib import Path

import numpy as np
import pytest
import torch

from dmarl_agent.features import ObsLayout
from dmarl_core.config import EnvConfig
from dmarl_sim.batch_env import BatchEnv
from dmarl_sim.testmaps import MapCase
from dmarl_train.happo import ValueNorm, anchor_kl, correction_factor, gae, happo_actor_updates, macro_gae
from dmarl_train.train_config import HappoConfig, PolicyConfig, RunConfig, TrainConfig
from dmarl_train.train_primitive import agent_samples, collect

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "case4"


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


def test_kl_anchor_holds_the_update_near_the_warm_start():
    import copy

    from dmarl_agent.frontier import FrontierActor
    from dmarl_agent.frontier_layout import CANDIDATE_FEATURES, CONTEXT_FEATURES, MAX_CANDIDATES, NUM_CHOICES
    from dmarl_train.happo import AgentSamples

    g = torch.Generator().manual_seed(1)
    S = 64
    feats = torch.randn(S, MAX_CANDIDATES, CANDIDATE_FEATURES, generator=g)
    context = torch.randn(S, CONTEXT_FEATURES, generator=g)
    mask = torch.rand(S, NUM_CHOICES, generator=g) > 0.3
    mask[:, 0] = True
    actions = torch.zeros(S, dtype=torch.long)  # always the first choice, always a large advantage
    adv = torch.linspace(1.0, 2.0, S)
    torch.manual_seed(0)
    warm = FrontierActor(16)
    with torch.no_grad():
        warm_logits = warm(feats, context, mask)
        old = torch.log_softmax(warm_logits, -1)[:, 0]
    # the same network: KL 0, and masked choices (probability ~0 under both) add nothing
    assert anchor_kl(torch.log_softmax(warm_logits, -1), torch.log_softmax(warm_logits, -1)).abs().max() < 1e-6
    drift = {}
    for coef in (0.0, 5.0):
        actor = copy.deepcopy(warm)
        optim = torch.optim.Adam(actor.parameters(), lr=3e-2)
        tc = TrainConfig(happo=HappoConfig(epochs=20, minibatches=1, clip=10.0, kl_coef=coef))
        samples = AgentSamples((feats, context), mask, actions, old, adv)
        stats = happo_actor_updates([actor], [optim], lambda k, s=samples: s, tc, np.array([0]),
                                    anchor=copy.deepcopy(warm).requires_grad_(False))
        assert ("losses/anchor_kl" in stats) == (coef > 0)
        with torch.no_grad():
            drift[coef] = float(anchor_kl(torch.log_softmax(actor(feats, context, mask), -1),
                                          torch.log_softmax(warm_logits, -1)).mean())
    assert drift[0.0] > 0.5  # unanchored, the update runs far from the warm start
    assert drift[5.0] < 0.25 * drift[0.0]


def test_kl_coef_and_shared_draws_are_checked():
    from dmarl_train.train_config import FrontierConfig

    with pytest.raises(ValueError, match="--shared-draws shapes HAPPO's sampled rollouts"):
        TrainConfig(policy=PolicyConfig(action_space="frontier"),
                    frontier=FrontierConfig(shared_draws=True, frontier_learner="es")).validate()

    with pytest.raises(ValueError, match="--kl-coef must be >= 0"):
        TrainConfig(happo=HappoConfig(kl_coef=-0.1)).validate()
    with pytest.raises(ValueError, match="--kl-coef anchors HAPPO"):
        TrainConfig(happo=HappoConfig(kl_coef=0.1)).validate()  # the primitive trainer has no warm start
    with pytest.raises(ValueError, match="--kl-coef anchors HAPPO"):
        TrainConfig(happo=HappoConfig(kl_coef=0.1), policy=PolicyConfig(action_space="frontier"),
                    frontier=FrontierConfig(frontier_learner="es", imitation_iterations=2)).validate()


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


def test_shared_draws_make_teammates_comm_together():
    """With --shared-draws the agents of a world sample from one uniform a step: two agents in range, each with
    comm at about even odds, then choose comm in the same steps far more often than with a uniform each."""
    from dmarl_agent.frontier import FrontierActor
    from dmarl_agent.frontier_layout import CANDIDATE_FEATURES, COMM_CHOICE
    from dmarl_train.frontier_rollout import collect
    from dmarl_train.train_config import FrontierConfig

    cfg = EnvConfig(grid_size=20, horizon=30, num_agents=2, coverage_target=1.0)
    grid = np.zeros((20, 20), np.int8)
    cases = [MapCase(f"open{i}", grid, np.array([[9, 9], [9, 10]])) for i in range(4)]
    torch.manual_seed(0)
    actor = FrontierActor(16)
    with torch.no_grad():
        actor.preference[CANDIDATE_FEATURES + 1] = 2.0  # comm's bias: about even odds against the targets
    agree = {}
    for shared in (False, True):
        tc = TrainConfig(env=cfg, run=RunConfig(num_worlds=4), policy=PolicyConfig(action_space="frontier", hidden=16),
                         frontier=FrontierConfig(shared_draws=shared))
        r = collect(BatchEnv(cfg, 4, autoreset=False), actor, tc, cases, torch.Generator().manual_seed(3), False)
        comm = r.choices == COMM_CHOICE  # (T, B, 2)
        both_allowed = r.masks[:-1, :, :, COMM_CHOICE].all(-1) & r.alive
        share = comm[..., 0][both_allowed].float().mean()
        assert 0.2 < share < 0.8  # comm really is at even odds
        agree[shared] = float((comm[..., 0] == comm[..., 1])[both_allowed].float().mean())
    assert agree[True] > 0.85 and agree[True] > agree[False] + 0.2, agree
