"""Evolution strategies on the frontier actor's preference term (Salimans et al. 2017): antithetic perturbations,
each scored by whole greedy episodes of the reward case on shared maps (common random numbers), one Adam step up the
estimated gradient. The scoring runs in shards on the pool's workers."""


from __future__ import annotations

import numpy as np
import torch

from dmarl_agent.frontier import (
    FrontierActor,
    FrontierMemory,
)
from dmarl_agent.frontier_layout import DEFAULT_RULES, CandidateRules
from dmarl_agent.policy import Draws, FrontierView, act_frontier
from dmarl_core.observation import BatchObs
from dmarl_sim.batch_env import BatchEnv
from dmarl_sim.rollout import Rollout

from .run import (
    Shard,
    split_worlds,
)
from .train_config import TrainConfig
from .workers import shard_env, shard_generator, shard_network


def es_scores(env: BatchEnv, actor: FrontierActor, preferences: torch.Tensor, cases, num_maps: int,
              gen: torch.Generator, gamma: float, shard: Shard | None = None,
              rules: CandidateRules = DEFAULT_RULES) -> tuple[np.ndarray, np.ndarray]:
    """Whole greedy episodes of the worlds of an ES iteration (or of a shard of them): world w runs with the
    preference term preferences[w] on cases[w]. The iteration's worlds are members x `num_maps` maps, member-major,
    and every member sees the same planner uniforms on the same map (common random numbers, so a pair's
    difference is its behaviour, not its luck). Returns per world the mean over agents of the discounted return of
    the reward case, and the steps to the coverage target (horizon if not reached)."""
    N = env.num_agents
    shard = shard or Shard.whole(env.num_worlds)
    env.reset(maps=[c.grid for c in cases], starts=[c.starts for c in cases])
    memory = FrontierMemory(env.num_worlds * N, env.height, env.width, rules)
    memory.assign_headings(np.tile(np.arange(N), env.num_worlds), N)
    rows = preferences.repeat_interleave(N, 0)  # agent rows inside each world

    def decide(obs: BatchObs, _t: int) -> np.ndarray:
        per_map = torch.rand(num_maps * N, generator=gen, dtype=torch.float64)
        move_u = shard.rows(per_map.repeat(shard.total // num_maps), N).numpy()
        d = act_frontier(actor, memory, FrontierView.of_batch(obs), Draws(None, move_u), env.cfg.comm_cells,
                         preference=rows)
        return d.actions.reshape(env.num_worlds, N)

    rollout = Rollout(env, decide, gamma=gamma).run()
    return rollout.discounted.mean(1), rollout.steps_to_target()


def es_shard(cache: dict, tc: TrainConfig, cfg, weights: dict, gen_state: torch.Tensor, preferences: torch.Tensor,
             cases, num_maps: int, shard: Shard) -> tuple[np.ndarray, np.ndarray]:
    """`es_scores` of one shard, in whichever process the pool runs it (`workers.ShardFn`)."""
    actor = shard_network(lambda: FrontierActor(tc.policy.hidden), weights)
    return es_scores(shard_env(cache, cfg, shard.count), actor, preferences, cases, num_maps,
                     shard_generator(gen_state), tc.happo.gamma, shard, tc.candidate_rules())


def es_worlds(preferences: torch.Tensor, cases) -> tuple[torch.Tensor, list]:
    """The worlds of an ES iteration, member-major: each member's preference term on each of the maps."""
    return preferences.repeat_interleave(len(cases), 0), [c for _ in range(len(preferences)) for c in cases]


def es_fitness(pool, tc: TrainConfig, cfg, actor: FrontierActor, preferences: torch.Tensor, cases,
               gen: torch.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Score each of P preference terms by whole greedy episodes on the same maps (`es_scores` over every
    member's worlds, in shards of `shard_worlds` on the pool's workers). Returns per member the mean over its
    worlds of the return and of the steps to the coverage target."""
    P, B = len(preferences), len(cases)
    world_prefs, world_cases = es_worlds(preferences, cases)
    shards = split_worlds(P * B, tc.run.shard_worlds)
    parts = pool.map(es_shard, [(s.take(world_prefs), s.take(world_cases), B, s) for s in shards],
                     shared=(tc, cfg, actor.state_dict(), gen.get_state()))
    returns = np.concatenate([p[0] for p in parts])
    steps = np.concatenate([p[1] for p in parts])
    return returns.reshape(P, B).mean(1), steps.reshape(P, B).mean(1)


def es_update(pool, env_cfg, actor: FrontierActor, optim, cases, gen: torch.Generator, tc: TrainConfig) -> dict:
    """One step of evolution strategies (Salimans et al. 2017) on the actor's preference term (the coordinates of
    `es_search`): antithetic
    perturbations theta +- sigma eps, each scored by `es_fitness`, the gradient estimate
    sum_p (F+_p - F-_p) eps_p / (2 P sigma) with F in units of the population's standard deviation, one Adam step
    up it. The agents share the actor, and the score is the team's mean return: a cooperative objective."""
    theta = actor.preference.detach()
    searched = torch.zeros(theta.numel())
    searched[tc.es_coordinates()] = 1.0
    eps = torch.randn(tc.es.pairs, theta.numel(), generator=gen) * searched  # the other coordinates stay put
    population = torch.cat([theta + tc.es.sigma * eps, theta - tc.es.sigma * eps])
    fitness, steps = es_fitness(pool, tc, env_cfg, actor, population, cases, gen)
    scale = max(float(fitness.std()), 1e-8)
    diff = torch.from_numpy((fitness[: tc.es.pairs] - fitness[tc.es.pairs:]) / scale).float()
    grad = (diff[:, None] * eps).sum(0) / (2 * tc.es.pairs * tc.es.sigma)
    optim.zero_grad()
    actor.preference.grad = -grad  # Adam descends; the return is to go up
    optim.step()
    return {"charts/es_return_mean": float(fitness.mean()), "charts/es_return_std": float(fitness.std()),
            "charts/es_steps_mean": float(steps.mean()), "losses/es_grad_norm": float(grad.norm()),
            "losses/es_preference_norm": float(actor.preference.detach().norm())}
