"""HAPPO over learned frontier selection (`dmarl_agent.frontier`), readable top to bottom.

One shared actor and one critic for teams of any size. One iteration: draw a team size and a map size
(`team_sizes` x `grid_sizes`), reset B worlds on fresh training maps, roll them out for up to T = horizon steps
(until every world has finished), compute per-agent GAE advantages with the critic, then the HAPPO sequential
update (`happo.happo_actor_updates`: a random agent order, the correction factor M carried from agent to agent)
and the critic. The actor is shared, so updating for agent k moves every agent's policy; M still carries the
ratios of the agents updated before k, as in the heterogeneous case (docs/training.md).

The first `imitation_iterations` iterations are a warm start: the teacher (MinPos over the candidates, comm every
COMM_PHASES steps when a teammate is in range) acts, and the actor learns its choices by cross-entropy while the
critic learns the teacher's returns. Without it HAPPO starts from a uniform choice of target every step, which
only dithers. Everything after it is HAPPO on the reward case of `env`, or, with `frontier_learner="es"`,
evolution strategies on the actor's linear preference term (`es_update`): each iteration scores antithetic
perturbations by whole greedy episodes of the reward case on shared maps, so a change that only pays when it is
kept for a whole episode (prefer the larger unknown area, every step) is credited as a whole.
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

from dmarl_sim import seeds
from dmarl_sim.actions import COMM
from dmarl_sim.batch_env import BatchEnv, BatchObs
from dmarl_sim.evaluation import evaluate
from dmarl_sim.rollout import Rollout

from .checkpoint import save_training_state, training_tensors, write_model
from .frontier import (
    BLOCK,
    CANDIDATE_FEATURES,
    HOLD_CHOICE,
    MAX_CANDIDATES,
    STAY_CHOICE,
    FrontierActor,
    FrontierCritic,
    FrontierMemory,
    TeamCritic,
    candidates,
    choice_mask,
)
from .happo import AgentSamples, ValueNorm, critic_update, gae, happo_actor_updates, macro_gae
from .policy import FrontierPolicy, act_frontier_batch
from .run import (
    MetricsLog,
    agent_order,
    iteration_generators,
    model_meta,
    note_rounding,
    progress,
    progress_bar,
    start_or_resume,
    training_maps,
    validation_maps,
)
from .train_config import TrainConfig

IMITATION_SMOOTHING = 0.1  # keeps the warm-started policy stochastic enough for HAPPO to explore other choices
IMITATION_LR = 1e-3  # the warm start's own Adam (supervised: a larger step than HAPPO's)
IMITATION_EPOCHS = 8
FRONTIER_LAYOUT = {"kind": "frontier", "block": BLOCK, "candidates": MAX_CANDIDATES, "features": CANDIDATE_FEATURES}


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
    stats: dict
    team: tuple[torch.Tensor, ...] = ()  # team critic: state (T+1, B, 2, H, W), cells, targets (T+1, B, N, 2)

    def critic_inputs(self, steps: slice) -> tuple[torch.Tensor, ...]:
        """(feats, context, valid, world[, state, positions, targets]) of the given steps, flattened over (step,
        world)."""
        return (self.feats[steps].flatten(0, 1), self.context[steps].flatten(0, 1),
                self.masks[steps][..., :MAX_CANDIDATES].flatten(0, 1), self.world[steps].flatten(0, 1),
                *(x[steps].flatten(0, 1) for x in self.team))


def collect(env: BatchEnv, actor: FrontierActor, tc: TrainConfig, cases, gen: torch.Generator,
            teacher: bool) -> FrontierRollout:
    B, N, T = env.num_worlds, env.num_agents, env.cfg.horizon
    env.reset(maps=[c.grid for c in cases], starts=[c.starts for c in cases])
    M = B * N
    memory = FrontierMemory(M, env.height, env.width)
    feats, context, masks, world = [], [], [], []
    choices, logp, rewards, alive, terminal = [], [], [], [], []
    team: tuple[list, list, list] = ([], [], [])  # the team critic's inputs (tc.critic == "team")

    def note_team() -> None:
        if tc.critic == "team":
            for store, x in zip(team, (env.state(), env.pos, memory.target.reshape(B, N, 2))):
                store.append(torch.from_numpy(x.copy()))

    def decide(obs: BatchObs, _t: int) -> np.ndarray:
        u = torch.rand(M, 2, generator=gen, dtype=torch.float64).numpy()
        d = act_frontier_batch(actor, memory, obs, u[:, 0], u[:, 1], env.cfg.comm_cells, teacher=teacher,
                               hold_steps=tc.hold_steps)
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
    term_t = torch.stack(terminal)
    stats = {
        "charts/episode_reward": float(ep_reward.mean()),
        "charts/episode_steps": float(env.t.mean()),
        "charts/team_size": N, "charts/grid_size": env.height,
        **{f"charts/share_{kind}": share for kind, share in rollout.shares.items()},
        "charts/collisions_per_episode": float(env.collisions.mean()),
        "charts/success_rate": float(term_t.any(0).float().mean()),
    }
    return FrontierRollout(torch.stack(feats), torch.stack(context), torch.stack(masks), torch.stack(world),
                           torch.stack(choices), torch.stack(logp),
                           torch.stack(rewards).float(), torch.stack(alive), term_t, stats,
                           tuple(torch.stack(x) for x in team if x))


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


def es_fitness(env: BatchEnv, actor: FrontierActor, preferences: torch.Tensor, cases, gen: torch.Generator,
               gamma: float, hold_steps: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Score each of P preference terms by whole greedy episodes on the same maps: `env` holds P x len(cases)
    worlds (member-major), every member sees the same maps, starts and planner uniforms (common random numbers,
    so a pair's difference is its behaviour, not its luck). Returns, per member, the mean over worlds and agents
    of the discounted return of the reward case, and the mean steps to the coverage target (horizon if not)."""
    P, B, N = len(preferences), len(cases), env.num_agents
    env.reset(maps=[c.grid for _ in range(P) for c in cases], starts=[c.starts for _ in range(P) for c in cases])
    memory = FrontierMemory(P * B * N, env.height, env.width)
    rows = preferences.repeat_interleave(B * N, 0)  # world w = member * B + map, agent rows inside it

    def decide(obs: BatchObs, _t: int) -> np.ndarray:
        move_u = np.tile(torch.rand(B * N, generator=gen, dtype=torch.float64).numpy(), P)
        d = act_frontier_batch(actor, memory, obs, None, move_u, env.cfg.comm_cells, preference=rows,
                               hold_steps=hold_steps)
        return d.actions.reshape(P * B, N)

    rollout = Rollout(env, decide, gamma=gamma).run()
    return rollout.discounted.mean(1).reshape(P, B).mean(1), rollout.steps_to_target().reshape(P, B).mean(1)


def es_update(env: BatchEnv, actor: FrontierActor, optim, cases, gen: torch.Generator, tc: TrainConfig) -> dict:
    """One step of evolution strategies (Salimans et al. 2017) on the actor's preference term (the coordinates of
    `es_search`): antithetic
    perturbations theta +- sigma eps, each scored by `es_fitness`, the gradient estimate
    sum_p (F+_p - F-_p) eps_p / (2 P sigma) with F in units of the population's standard deviation, one Adam step
    up it. The agents share the actor, and the score is the team's mean return: a cooperative objective."""
    theta = actor.preference.detach()
    searched = torch.zeros(theta.numel())
    searched[tc.es_coordinates()] = 1.0
    eps = torch.randn(tc.es_pairs, theta.numel(), generator=gen) * searched  # the other coordinates stay put
    population = torch.cat([theta + tc.es_sigma * eps, theta - tc.es_sigma * eps])
    fitness, steps = es_fitness(env, actor, population, cases, gen, tc.gamma, tc.hold_steps)
    scale = max(float(fitness.std()), 1e-8)
    diff = torch.from_numpy((fitness[: tc.es_pairs] - fitness[tc.es_pairs:]) / scale).float()
    grad = (diff[:, None] * eps).sum(0) / (2 * tc.es_pairs * tc.es_sigma)
    optim.zero_grad()
    actor.preference.grad = -grad  # Adam descends; the return is to go up
    optim.step()
    return {"charts/es_return_mean": float(fitness.mean()), "charts/es_return_std": float(fitness.std()),
            "charts/es_steps_mean": float(steps.mean()), "losses/es_grad_norm": float(grad.norm()),
            "losses/es_preference_norm": float(actor.preference.detach().norm())}


def is_es_iteration(tc: TrainConfig, it: int) -> bool:
    return tc.frontier_learner == "es" and it >= tc.imitation_iterations


def iteration_worlds(tc: TrainConfig, it: int) -> int:
    """Worlds iteration `it` rolls out: B, or B for each of the 2 x es_pairs members of an ES iteration."""
    return (2 * tc.es_pairs if is_es_iteration(tc, it) else 1) * tc.num_worlds


def iteration_env_steps(tc: TrainConfig, it: int) -> int:
    """Environment steps iteration `it` may take: its worlds x T."""
    return iteration_worlds(tc, it) * tc.env.horizon


def num_iterations(tc: TrainConfig) -> int:
    """Iterations of a run: the warm start, then as many as `total_steps` allows."""
    warm = tc.imitation_iterations * iteration_env_steps(tc, 0)
    rest = max(0, tc.total_steps - warm)
    return tc.imitation_iterations + math.ceil(rest / iteration_env_steps(tc, tc.imitation_iterations))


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
        for mb in torch.randperm(len(target)).chunk(tc.minibatches):
            logits = actor(feats[mb], context[mb], mask[mb])
            logp = torch.log_softmax(logits, -1)
            allowed = mask[mb].float()
            spread = (logp * allowed).sum(-1) / allowed.sum(-1)  # smoothing over the allowed choices only
            picked = logp.gather(1, target[mb, None])[:, 0]
            loss = -((1 - IMITATION_SMOOTHING) * picked + IMITATION_SMOOTHING * spread).mean()
            optim.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(actor.parameters(), tc.max_grad_norm)
            optim.step()
            losses.append(loss.item())
            hits.append((logits.argmax(-1) == target[mb]).float().mean().item())
    return {"losses/imitation": float(np.mean(losses)), "losses/imitation_accuracy": float(np.mean(hits))}


def train_frontier(tc: TrainConfig, log=print) -> Path:
    tc.validate()
    if tc.action_space != "frontier":
        raise ValueError(f"train_frontier trains --action-space frontier, got {tc.action_space!r}")
    torch.set_num_threads(tc.threads)
    torch.manual_seed(tc.seed)
    out = Path(tc.out)
    cfg = tc.env
    actor = FrontierActor(tc.hidden)
    critic = TeamCritic(tc.hidden) if tc.critic == "team" else FrontierCritic(tc.hidden)
    optim = torch.optim.Adam(actor.parameters(), lr=tc.lr, eps=1e-5)
    critic_optim = torch.optim.Adam(critic.parameters(), lr=tc.critic_lr, eps=1e-5)
    # not part of the --resume state: a run resumed inside the warm start restarts this optimiser's moments
    imitation_optim = torch.optim.Adam(actor.parameters(), lr=IMITATION_LR)
    es_optim = torch.optim.Adam([actor.preference], lr=tc.es_lr)
    learner_optim = es_optim if tc.frontier_learner == "es" else optim  # the optimiser whose state --resume restores
    vnorm = ValueNorm(1)  # one scale for every agent: teams differ in size from iteration to iteration
    start_it, wall_before = start_or_resume(tc, out, [actor], critic, [learner_optim], critic_optim, vnorm, log)
    settings = [(n, g) for n in tc.sizes("team_sizes") for g in tc.sizes("grid_sizes")]
    iterations = num_iterations(tc)
    note_rounding(tc, iterations, sum(iteration_env_steps(tc, it) for it in range(iterations)), log)
    envs: dict[tuple[int, int, int], BatchEnv] = {}
    val_cases = validation_maps(cfg, tc.eval_maps)
    logger = MetricsLog(out / "logs", tc.log_tensorboard, resume_from=start_it)
    t_start = time.perf_counter()
    latest_eval = "-"
    env_steps = sum(iteration_env_steps(tc, i) for i in range(start_it))
    for it in range(start_it, iterations):
        t0 = time.perf_counter()
        rng = seeds.iteration_rng(tc.seed, it, seeds.TRAIN_SETTING)
        n, g = settings[int(rng.integers(len(settings)))]
        imitating = it < tc.imitation_iterations
        es_step = is_es_iteration(tc, it)
        worlds = iteration_worlds(tc, it)
        if (n, g, worlds) not in envs:
            envs[(n, g, worlds)] = BatchEnv(cfg.replace(num_agents=n, grid_size=g), worlds, autoreset=False)
        env = envs[(n, g, worlds)]
        gen = iteration_generators(tc.seed, it)
        cases = training_maps(tc.seed, it, env.cfg, tc.num_worlds)
        env_steps += iteration_env_steps(tc, it)
        if es_step:
            metrics = es_update(env, actor, es_optim, cases, gen, tc)
            samples = int(metrics["charts/es_steps_mean"] * worlds * n)
            t2 = time.perf_counter()
            metrics.update({"charts/team_size": n, "charts/grid_size": g,
                            "charts/rollout_samples_per_s": samples / (t2 - t0)})
            kind = f"es N={n} G={g} return {metrics['charts/es_return_mean']:.2f}"
        else:
            rollout = collect(env, actor, tc, cases, gen, imitating)
            t1 = time.perf_counter()
            T = len(rollout.choices)
            with torch.no_grad():
                values = vnorm.denormalize(critic(*rollout.critic_inputs(slice(0, T + 1))).unsqueeze(-1))[..., 0]
            values = values.view(T + 1, tc.num_worlds, n)
            adv, returns = gae(rollout.rewards, rollout.alive, rollout.terminal, values, tc.gamma, tc.gae_lambda)
            if tc.hold_steps and not imitating:  # the actor's advantages over its decisions; the critic's per step
                adv = macro_gae(rollout.rewards, rollout.alive, rollout.terminal, values,
                                rollout.choices != HOLD_CHOICE, tc.gamma, tc.gae_lambda)
            if imitating:
                metrics = imitation_update(actor, imitation_optim, rollout, tc)
            else:
                order = agent_order(tc.seed, it, n)
                metrics = happo_actor_updates([actor] * n, [optim] * n, partial(agent_samples, rollout, adv), tc,
                                              order)
                metrics["charts/agent_order"] = "".join(map(str, order))
            alive = rollout.alive.reshape(-1)
            inputs = tuple(x.view(T * tc.num_worlds, *x.shape[1:])[alive]
                           for x in rollout.critic_inputs(slice(0, T)))
            metrics.update(critic_update(critic, critic_optim, vnorm, inputs, returns.reshape(-1, n)[alive], tc))
            t2 = time.perf_counter()
            samples = int(rollout.alive.sum()) * n
            metrics.update(rollout.stats)
            metrics.update({"charts/rollout_samples_per_s": samples / (t1 - t0),
                            "charts/update_samples_per_s": samples * tc.epochs / (t2 - t1)})
            kind = (f"{'imitation' if imitating else 'happo'} N={n} G={g} "
                        f"steps/ep {rollout.stats['charts/episode_steps']:.0f}")
        metrics.update({"charts/env_steps": env_steps, "charts/imitating": imitating})
        if (it + 1) % tc.eval_interval == 0 or it + 1 == iterations:
            policy = FrontierPolicy(actor, cfg, mode="greedy", seed=0, hold_steps=tc.hold_steps)
            res = evaluate(policy, cfg.replace(horizon=tc.eval_horizon), val_cases, record=None)
            metrics.update({"eval/robustness": res["robustness"], "eval/mean_steps": res["n_steps"]["mean"],
                            "eval/share_comm": res["action_shares"]["comm"]})
            latest_eval = f"val steps {res['n_steps']['mean']:.1f} robust {res['robustness']:.2f}"
        wall = wall_before + time.perf_counter() - t_start
        logger.write(it, metrics)
        progress(f"{progress_bar(it + 1, iterations)} {kind} {samples / (t2 - t0):.0f} samples/s | {latest_eval}")
        if (it + 1) % tc.checkpoint_interval == 0 or it + 1 == iterations:
            meta = model_meta(tc, FRONTIER_LAYOUT, it + 1, env_steps, wall, "greedy", action_space="frontier",
                              team_sizes=tc.sizes("team_sizes"), grid_sizes=tc.sizes("grid_sizes"),
                              hold_steps=tc.hold_steps, critic=tc.critic)
            save_training_state(out, it, training_tensors([actor], critic, [learner_optim], critic_optim, vnorm),
                                {"wall_clock_s": wall, "config": asdict(tc)})
            write_model(out, [actor], critic, meta)
    progress(None)
    logger.close()
    return out
