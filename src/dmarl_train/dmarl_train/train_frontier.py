"""HAPPO over learned frontier selection (`dmarl_agent.frontier`), readable top to bottom.

One shared actor and one critic for teams of any size. One iteration: draw a team size and a map size
(`team_sizes` x `grid_sizes`), reset B worlds on fresh training maps, roll them out for up to T = horizon steps
(until every world has finished), compute per-agent GAE advantages with the critic, then the HAPPO sequential
update (`happo.happo_actor_updates`: a random agent order, the correction factor M carried from agent to agent)
and the critic. The actor is shared, so updating for agent k moves every agent's policy; M still carries the
ratios of the agents updated before k, as in the heterogeneous case (docs/training.md).

The first `imitation_iterations` iterations are a warm start: the teacher (`teacher.Teacher`: MinPos over the
candidates, or the utility candidate with `teacher_target="utility"`; comm every `teacher_comm_period` steps when a
teammate is in range, or with 0 when a teammate arrives in range) acts, and the actor learns its choices by cross-
entropy while the critic learns the teacher's returns. Without the warm start HAPPO starts from a uniform choice of
target every step, which only dithers. Everything after it is HAPPO on the reward case of `env`, or, with
`frontier_learner="es"`, evolution strategies on the actor's linear preference term (`es_update`): each iteration
scores antithetic perturbations by whole greedy episodes of the reward case on shared maps, so a change that only
pays when it is kept for a whole episode (prefer the larger unknown area, every step) is credited as a whole. The
candidates follow the run's `CandidateRules` (ghosts, random ties, teammates' windows), which the model records and
keeps when deployed.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch
from torch import nn

from dmarl_agent.checkpoint import save_training_state, training_tensors, write_model
from dmarl_agent.frontier import (
    BLOCK,
    CANDIDATE_FEATURES,
    HOLD_CHOICE,
    MAX_CANDIDATES,
    FrontierActor,
    FrontierCritic,
    FrontierMemory,
    TeamCritic,
    candidates,
    choice_mask,
)
from dmarl_agent.frontier_layout import CONTEXT_FEATURES, DEFAULT_RULES, STAY_CHOICE, CandidateRules
from dmarl_agent.policy import Draws, FrontierPolicy, FrontierView, act_frontier
from dmarl_core import seeds
from dmarl_core.actions import COMM
from dmarl_core.observation import BatchObs
from dmarl_sim.batch_env import BatchEnv
from dmarl_sim.evaluation import evaluate
from dmarl_sim.rollout import Rollout, action_shares

from .happo import AgentSamples, ValueNorm, critic_update, gae, happo_actor_updates, macro_gae
from .run import (
    MetricsLog,
    Shard,
    agent_order,
    iteration_generators,
    model_meta,
    note_rounding,
    progress,
    progress_bar,
    split_worlds,
    start_or_resume,
    training_maps,
    validation_maps,
    write_workers,
)
from .teacher import Teacher
from .train_config import TrainConfig
from .workers import make_pool, shard_env, shard_generator, shard_network

IMITATION_SMOOTHING = 0.1  # keeps the warm-started policy stochastic enough for HAPPO to explore other choices
IMITATION_LR = 1e-3  # the warm start's own Adam (supervised: a larger step than HAPPO's)
IMITATION_EPOCHS = 8
FRONTIER_LAYOUT = {"kind": "frontier", "block": BLOCK, "candidates": MAX_CANDIDATES, "features": CANDIDATE_FEATURES,
                   "context": CONTEXT_FEATURES}


@dataclass
class FrontierRollout:
    feats: torch.Tensor  # (T+1, B, N, K, F) candidate features (the last: the final observation, for V(s_T))
    context: torch.Tensor  # (T+1, B, N, C)
    masks: torch.Tensor  # (T+1, B, N, K+2) bool choice masks
    world: torch.Tensor  # (T+1, B, 2) coverage and clock (critic only)
    choices: torch.Tensor  # (T, B, N) chosen slot
    logp: torch.Tensor  # (T, B, N) log pi_old(choice | o)
    rewards: torch.Tensor  # (T, B, N)
    alive: torch.Tensor  # (T, B) the world had not finished before step t
    terminal: torch.Tensor  # (T, B) the world terminated (coverage reached) at step t
    episode: np.ndarray  # (B, 3) per world: its agents' mean reward summed over its steps, its steps, collisions
    counts: np.ndarray  # (3,) moves, stays, comms of the live worlds
    grid_size: int
    team: tuple[torch.Tensor, ...] = ()  # team critic: state (T+1, B, 2, H, W), cells, targets (T+1, B, N, 2)

    def critic_inputs(self, steps: slice) -> tuple[torch.Tensor, ...]:
        """(feats, context, valid, world[, state, positions, targets]) of the given steps, flattened over (step,
        world)."""
        return (self.feats[steps].flatten(0, 1), self.context[steps].flatten(0, 1),
                self.masks[steps][..., :MAX_CANDIDATES].flatten(0, 1), self.world[steps].flatten(0, 1),
                *(x[steps].flatten(0, 1) for x in self.team))

    @property
    def stats(self) -> dict:
        return {
            "charts/episode_reward": float(self.episode[:, 0].mean()),
            "charts/episode_steps": float(self.episode[:, 1].mean()),
            "charts/team_size": self.choices.shape[2], "charts/grid_size": self.grid_size,
            **{f"charts/share_{kind}": share for kind, share in action_shares(self.counts).items()},
            "charts/collisions_per_episode": float(self.episode[:, 2].mean()),
            "charts/success_rate": float(self.terminal.any(0).float().mean()),
        }


def merge_rollouts(parts: list[FrontierRollout]) -> FrontierRollout:
    """The shards of one iteration (`collect` with a Shard each, in world order) as the one rollout the whole
    iteration gives in one process. A shard whose worlds all finished early is padded to the longest: its step
    tensors with dead steps (alive False), its observations with its final one; both are masked out of every
    update, so the update is the one-process update bit for bit."""
    if len(parts) == 1:
        return parts[0]
    T = max(len(p.choices) for p in parts)

    def pad(x: torch.Tensor, length: int, repeat_last: bool) -> torch.Tensor:
        if len(x) == length:
            return x
        fill = x[-1:].expand(length - len(x), *x.shape[1:]) if repeat_last else x.new_zeros(length - len(x),
                                                                                            *x.shape[1:])
        return torch.cat([x, fill])

    def cat(name: str, repeat_last: bool) -> torch.Tensor:
        length = T + 1 if repeat_last else T
        return torch.cat([pad(getattr(p, name), length, repeat_last) for p in parts], 1)

    team = tuple(torch.cat([pad(p.team[i], T + 1, True) for p in parts], 1) for i in range(len(parts[0].team)))
    return FrontierRollout(cat("feats", True), cat("context", True), cat("masks", True), cat("world", True),
                           cat("choices", False), cat("logp", False), cat("rewards", False), cat("alive", False),
                           cat("terminal", False), np.concatenate([p.episode for p in parts]),
                           np.sum([p.counts for p in parts], axis=0), parts[0].grid_size, team)


def collect(env: BatchEnv, actor: FrontierActor, tc: TrainConfig, cases, gen: torch.Generator,
            teacher: bool, shard: Shard | None = None) -> FrontierRollout:
    """Roll the worlds of `cases` out with the actor (or the teacher). `shard`: these are worlds [first, first +
    count) of an iteration of `total` (a rollout worker's part); the draws are made for all and cut to them."""
    B, N, T = env.num_worlds, env.num_agents, env.cfg.horizon
    shard = shard or Shard.whole(B)
    env.reset(maps=[c.grid for c in cases], starts=[c.starts for c in cases])
    M = B * N
    memory = FrontierMemory(M, env.height, env.width, tc.candidate_rules())
    feats, context, masks, world = [], [], [], []
    choices, logp, rewards, alive, terminal = [], [], [], [], []
    team: tuple[list, list, list] = ([], [], [])  # the team critic's inputs (tc.policy.critic == "team")

    def note_team() -> None:
        if tc.policy.critic == "team":
            for store, x in zip(team, (env.state(), env.pos, memory.target.reshape(B, N, 2))):
                store.append(torch.from_numpy(x.copy()))

    rule = Teacher(tc.frontier.teacher_target, tc.frontier.teacher_comm_period)

    def decide(obs: BatchObs, _t: int) -> np.ndarray:
        u = shard.rows(torch.rand(shard.total * N, 2, generator=gen, dtype=torch.float64), N).numpy()
        view, draws = FrontierView.of_batch(obs), Draws(u[:, 0], u[:, 1])
        if teacher:
            d = rule.act(actor, memory, view, draws, env.cfg.comm_cells)
        else:
            d = act_frontier(actor, memory, view, draws, env.cfg.comm_cells)
        feats.append(d.candidates.features.view(B, N, MAX_CANDIDATES, -1))
        context.append(d.candidates.context.view(B, N, -1))
        masks.append(d.mask.view(B, N, -1))
        world.append(torch.from_numpy(np.stack([env.coverage, env.t / T], 1)).float())
        choices.append(torch.from_numpy(d.choices).view(B, N))
        logp.append(d.log_prob.view(B, N))
        note_team()
        return d.actions.reshape(B, N)

    ep_reward = np.zeros(B)
    rollout = Rollout(env, decide)
    for step in rollout:
        alive.append(torch.from_numpy(step.live))
        rewards.append(torch.from_numpy(step.rewards * step.live[:, None]))
        terminal.append(torch.from_numpy(step.terminated & step.live))
        ep_reward += step.rewards.mean(1) * step.live
    obs = env.obs()
    maps = obs.maps.reshape(M, 3, env.height, env.width)
    position = obs.position.reshape(M, 2)
    comm_allowed = obs.action_mask.reshape(M, -1)[:, COMM].astype(bool)
    last = candidates(maps[:, 1], maps[:, 2], position, memory, comm_allowed, env.cfg.comm_cells)
    feats.append(last.features.view(B, N, MAX_CANDIDATES, -1))
    context.append(last.context.view(B, N, -1))
    masks.append(choice_mask(last, comm_allowed).view(B, N, -1))
    world.append(torch.from_numpy(np.stack([env.coverage, env.t / T], 1)).float())
    note_team()
    live_steps = torch.stack(alive).sum(0).numpy().astype(float)  # a finished world's clock runs on; not its episode
    episode = np.stack([ep_reward, live_steps, env.collisions.astype(float)], 1)
    return FrontierRollout(torch.stack(feats), torch.stack(context), torch.stack(masks), torch.stack(world),
                           torch.stack(choices), torch.stack(logp),
                           torch.stack(rewards).float(), torch.stack(alive), torch.stack(terminal), episode,
                           rollout.counts.copy(), env.height, tuple(torch.stack(x) for x in team if x))


def agent_samples(r: FrontierRollout, adv: torch.Tensor, k: int) -> AgentSamples:
    """Agent k's alive samples (the actor's inputs: candidate features, context; its choice mask). With held
    targets (macro-actions) a held step is a sample of ratio 1 (`chosen` False), so every agent's samples stay
    aligned for HAPPO's correction factor."""
    T = len(r.choices)
    alive = r.alive.reshape(-1)
    choices = r.choices[:, :, k].reshape(-1)[alive]
    held = choices == HOLD_CHOICE
    return AgentSamples((r.feats[:T, :, k].flatten(0, 1)[alive], r.context[:T, :, k].flatten(0, 1)[alive]),
                        r.masks[:T, :, k].flatten(0, 1)[alive], torch.where(held, STAY_CHOICE, choices),
                        r.logp[:, :, k].reshape(-1)[alive], adv[:, :, k].reshape(-1)[alive],
                        ~held if bool(held.any()) else None)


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


def collect_shard(cache: dict, tc: TrainConfig, cfg, weights: dict, gen_state: torch.Tensor, cases, shard: Shard,
                  teacher: bool) -> FrontierRollout:
    """`collect` of one shard, in whichever process the pool runs it (`workers.ShardFn`)."""
    actor = shard_network(lambda: FrontierActor(tc.policy.hidden), weights)
    return collect(shard_env(cache, cfg, shard.count), actor, tc, cases, shard_generator(gen_state), teacher, shard)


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


def collect_shards(pool, tc: TrainConfig, cfg, actor: FrontierActor, cases, gen: torch.Generator,
                   teacher: bool) -> FrontierRollout:
    """`collect` of an iteration's worlds in shards of `shard_worlds` on the pool's workers, merged."""
    shards = split_worlds(len(cases), tc.run.shard_worlds)
    return merge_rollouts(pool.map(collect_shard, [(s.take(cases), s, teacher) for s in shards],
                                   shared=(tc, cfg, actor.state_dict(), gen.get_state())))


def is_es_iteration(tc: TrainConfig, it: int) -> bool:
    return tc.frontier.frontier_learner == "es" and it >= tc.frontier.imitation_iterations


def iteration_worlds(tc: TrainConfig, it: int) -> int:
    """Worlds iteration `it` rolls out: B, or B for each of the 2 x es_pairs members of an ES iteration."""
    return (2 * tc.es.pairs if is_es_iteration(tc, it) else 1) * tc.run.num_worlds


def iteration_env_steps(tc: TrainConfig, it: int) -> int:
    """Environment steps iteration `it` may take: its worlds x T."""
    return iteration_worlds(tc, it) * tc.env.horizon


def num_iterations(tc: TrainConfig) -> int:
    """Iterations of a run: the warm start, then as many as `total_steps` allows."""
    warm = tc.frontier.imitation_iterations * iteration_env_steps(tc, 0)
    rest = max(0, tc.run.total_steps - warm)
    return tc.frontier.imitation_iterations + math.ceil(rest / iteration_env_steps(tc,
                                                                                   tc.frontier.imitation_iterations))


def imitation_update(actor, optim, r: FrontierRollout, tc: TrainConfig) -> dict:
    """Cross-entropy of the actor on the teacher's choices (every agent's alive samples)."""
    T = len(r.choices)
    alive = r.alive[:, :, None].expand(-1, -1, r.choices.shape[2]).reshape(-1)
    feats = r.feats[:T].flatten(0, 2)[alive]
    context = r.context[:T].flatten(0, 2)[alive]
    mask = r.masks[:T].flatten(0, 2)[alive]
    target = r.choices.reshape(-1)[alive]  # the teacher acted, so its choices are the executed ones
    losses, hits = [], []
    for _ in range(IMITATION_EPOCHS):
        for mb in torch.randperm(len(target)).chunk(tc.happo.minibatches):
            logits = actor(feats[mb], context[mb], mask[mb])
            logp = torch.log_softmax(logits, -1)
            allowed = mask[mb].float()
            spread = (logp * allowed).sum(-1) / allowed.sum(-1)  # smoothing over the allowed choices only
            picked = logp.gather(1, target[mb, None])[:, 0]
            loss = -((1 - IMITATION_SMOOTHING) * picked + IMITATION_SMOOTHING * spread).mean()
            optim.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(actor.parameters(), tc.happo.max_grad_norm)
            optim.step()
            losses.append(loss.item())
            hits.append((logits.argmax(-1) == target[mb]).float().mean().item())
    return {"losses/imitation": float(np.mean(losses)), "losses/imitation_accuracy": float(np.mean(hits))}


def train_frontier(tc: TrainConfig, log=print) -> Path:
    tc.validate()
    if tc.policy.action_space != "frontier":
        raise ValueError(f"train_frontier trains --action-space frontier, got {tc.policy.action_space!r}")
    torch.set_num_threads(tc.run.threads)
    torch.manual_seed(tc.run.seed)
    out = Path(tc.run.out)
    cfg = tc.env
    actor = FrontierActor(tc.policy.hidden)
    critic = TeamCritic(tc.policy.hidden) if tc.policy.critic == "team" else FrontierCritic(tc.policy.hidden)
    optim = torch.optim.Adam(actor.parameters(), lr=tc.happo.lr, eps=1e-5)
    critic_optim = torch.optim.Adam(critic.parameters(), lr=tc.happo.critic_lr, eps=1e-5)
    # not part of the --resume state: a run resumed inside the warm start restarts this optimiser's moments
    imitation_optim = torch.optim.Adam(actor.parameters(), lr=IMITATION_LR)
    es_optim = torch.optim.Adam([actor.preference], lr=tc.es.lr)
    # the optimiser whose state --resume restores
    learner_optim = es_optim if tc.frontier.frontier_learner == "es" else optim
    vnorm = ValueNorm(1)  # one scale for every agent: teams differ in size from iteration to iteration
    start_it, wall_before = start_or_resume(tc, out, [actor], critic, [learner_optim], critic_optim, vnorm, log)
    settings = [(n, g) for n in tc.sizes("team_sizes") for g in tc.sizes("grid_sizes")]
    iterations = num_iterations(tc)
    note_rounding(tc, iterations, sum(iteration_env_steps(tc, it) for it in range(iterations)), log)
    pool = make_pool(tc.run.workers, tc.run.ray_address, log, on_change=partial(write_workers, out))
    val_cases = validation_maps(cfg, tc.run.eval_maps)
    logger = MetricsLog(out / "logs", tc.run.log_tensorboard, resume_from=start_it)
    t_start = time.perf_counter()
    latest_eval = "-"
    env_steps = sum(iteration_env_steps(tc, i) for i in range(start_it))
    try:
        for it in range(start_it, iterations):
            t0 = time.perf_counter()
            rng = seeds.iteration_rng(tc.run.seed, it, seeds.TRAIN_SETTING)
            n, g = settings[int(rng.integers(len(settings)))]
            imitating = it < tc.frontier.imitation_iterations
            es_step = is_es_iteration(tc, it)
            worlds = iteration_worlds(tc, it)
            world_cfg = cfg.replace(num_agents=n, grid_size=g)
            gen = iteration_generators(tc.run.seed, it)
            cases = training_maps(tc.run.seed, it, world_cfg, tc.run.num_worlds)
            env_steps += iteration_env_steps(tc, it)
            if es_step:
                metrics = es_update(pool, world_cfg, actor, es_optim, cases, gen, tc)
                samples = int(metrics["charts/es_steps_mean"] * worlds * n)
                t2 = time.perf_counter()
                metrics.update({"charts/team_size": n, "charts/grid_size": g,
                                "charts/rollout_samples_per_s": samples / (t2 - t0)})
                kind = f"es N={n} G={g} return {metrics['charts/es_return_mean']:.2f}"
            else:
                rollout = collect_shards(pool, tc, world_cfg, actor, cases, gen, imitating)
                t1 = time.perf_counter()
                T = len(rollout.choices)
                with torch.no_grad():
                    values = vnorm.denormalize(critic(*rollout.critic_inputs(slice(0, T + 1))).unsqueeze(-1))[..., 0]
                values = values.view(T + 1, tc.run.num_worlds, n)
                adv, returns = gae(rollout.rewards, rollout.alive, rollout.terminal, values, tc.happo.gamma,
                                   tc.happo.gae_lambda)
                # held targets: the actor's advantages over its decisions, the critic's per step
                if tc.frontier.hold_steps and not imitating:
                    adv = macro_gae(rollout.rewards, rollout.alive, rollout.terminal, values,
                                    rollout.choices != HOLD_CHOICE, tc.happo.gamma, tc.happo.gae_lambda)
                if imitating:
                    metrics = imitation_update(actor, imitation_optim, rollout, tc)
                else:
                    order = agent_order(tc.run.seed, it, n)
                    metrics = happo_actor_updates([actor] * n, [optim] * n, partial(agent_samples, rollout, adv), tc,
                                                  order)
                    metrics["charts/agent_order"] = "".join(map(str, order))
                alive = rollout.alive.reshape(-1)
                inputs = tuple(x.view(T * tc.run.num_worlds, *x.shape[1:])[alive]
                               for x in rollout.critic_inputs(slice(0, T)))
                metrics.update(critic_update(critic, critic_optim, vnorm, inputs, returns.reshape(-1, n)[alive], tc))
                t2 = time.perf_counter()
                samples = int(rollout.alive.sum()) * n
                metrics.update(rollout.stats)
                metrics.update({"charts/rollout_samples_per_s": samples / (t1 - t0),
                                "charts/update_samples_per_s": samples * tc.happo.epochs / (t2 - t1)})
                kind = (f"{'imitation' if imitating else 'happo'} N={n} G={g} "
                            f"steps/ep {rollout.stats['charts/episode_steps']:.0f}")
            metrics.update({"charts/env_steps": env_steps, "charts/imitating": imitating,
                            "charts/worker_restarts": pool.restarts, "charts/worker_bytes_out": pool.bytes_out,
                            "charts/worker_bytes_in": pool.bytes_in})
            if (it + 1) % tc.run.eval_interval == 0 or it + 1 == iterations:
                policy = FrontierPolicy(actor, cfg, mode="greedy", seed=0, rules=tc.candidate_rules())
                res = evaluate(policy, cfg.replace(horizon=tc.run.eval_horizon), val_cases, record=None)
                metrics.update({"eval/robustness": res["robustness"], "eval/mean_steps": res["n_steps"]["mean"],
                                "eval/share_comm": res["action_shares"]["comm"]})
                latest_eval = f"val steps {res['n_steps']['mean']:.1f} robust {res['robustness']:.2f}"
            wall = wall_before + time.perf_counter() - t_start
            logger.write(it, metrics)
            progress(f"{progress_bar(it + 1, iterations)} {kind} {samples / (t2 - t0):.0f} samples/s | {latest_eval}")
            if (it + 1) % tc.run.checkpoint_interval == 0 or it + 1 == iterations:
                meta = model_meta(tc, FRONTIER_LAYOUT, it + 1, env_steps, wall, "greedy", action_space="frontier",
                                  team_sizes=tc.sizes("team_sizes"), grid_sizes=tc.sizes("grid_sizes"),
                                  critic=tc.policy.critic, **tc.candidate_rules().as_meta())
                save_training_state(out, it, training_tensors([actor], critic, [learner_optim], critic_optim, vnorm),
                                    {"wall_clock_s": wall, "config": asdict(tc)})
                write_model(out, [actor], critic, meta)
    finally:
        pool.close()
    progress(None)
    logger.close()
    return out
