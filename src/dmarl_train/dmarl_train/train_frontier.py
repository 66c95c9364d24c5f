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
pays when it is kept for a whole episode (prefer the larger unknown area, every step) is credited as a whole; or,
with `frontier_learner="dagger"`, distillation of a privileged teacher (`dagger_iteration`): the actor acts, the
team-union oracle labels every state it reaches with its pick among the actor's own candidates (`oracle`), and
the actor is fitted on the latest iterations' labels. The candidates follow the run's `CandidateRules` (ghosts,
random ties, teammates' windows), which the model records and keeps when deployed.
"""

from __future__ import annotations

import copy
import math
import time
from collections import deque
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import cast

import torch

from dmarl_agent.checkpoint import load_model, load_training_state, save_training_state, training_tensors, write_model
from dmarl_agent.frontier import (
    BLOCK,
    CANDIDATE_FEATURES,
    HOLD_CHOICE,
    MAX_CANDIDATES,
    FrontierActor,
    FrontierCritic,
    TeamCritic,
)
from dmarl_agent.frontier_layout import CONTEXT_FEATURES
from dmarl_agent.policy import FrontierPolicy
from dmarl_core import seeds
from dmarl_core.config import EnvConfig
from dmarl_sim.evaluation import evaluate

from .es import es_update
from .frontier_rollout import agent_samples, collect_shards
from .happo import ValueNorm, critic_update, gae, happo_actor_updates, macro_gae
from .imitation import (
    IMITATION_LR,
    Samples,
    imitation_fit,
    imitation_samples,
    imitation_update,
    samples_from_tensors,
    samples_tensors,
)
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
    write_workers,
)
from .train_config import TrainConfig
from .workers import make_pool

DAGGER_MINIBATCH = 1024  # samples per DAgger minibatch
WARM_START = "warm_start"  # the model folder, inside the run's, of the actor at the end of its warm start
FRONTIER_LAYOUT = {"kind": "frontier", "block": BLOCK, "candidates": MAX_CANDIDATES, "features": CANDIDATE_FEATURES,
                   "context": CONTEXT_FEATURES}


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


@dataclass
class Learners:
    """The frontier trainer's networks and optimisers: the shared actor (HAPPO's Adam, the warm start's own, ES's
    on the preference term alone), the critic and its value normaliser."""

    actor: FrontierActor
    critic: torch.nn.Module
    optim: torch.optim.Optimizer
    critic_optim: torch.optim.Optimizer
    imitation_optim: torch.optim.Optimizer
    es_optim: torch.optim.Optimizer
    vnorm: ValueNorm
    anchor: FrontierActor | None = None  # the warm start's actor, frozen: HAPPO's KL anchor (happo.kl_coef)

    def freeze_anchor(self) -> None:
        """Keep a frozen copy of the actor as it is now (the end of the warm start) as the KL anchor, in eval mode
        as `load_model` gives it back on --resume (attention's inference path rounds differently)."""
        self.anchor = copy.deepcopy(self.actor).eval().requires_grad_(False)

    @classmethod
    def build(cls, tc: TrainConfig) -> Learners:
        actor = FrontierActor(tc.policy.hidden)
        critic = TeamCritic(tc.policy.hidden) if tc.policy.critic == "team" else FrontierCritic(tc.policy.hidden)
        return cls(actor, critic, torch.optim.Adam(actor.parameters(), lr=tc.happo.lr, eps=1e-5),
                   torch.optim.Adam(critic.parameters(), lr=tc.happo.critic_lr, eps=1e-5),
                   # --resume restores it with DAgger (its learner); otherwise a run resumed inside the warm start
                   # restarts its moments
                   torch.optim.Adam(actor.parameters(), lr=IMITATION_LR),
                   torch.optim.Adam([actor.preference], lr=tc.es.lr),
                   ValueNorm(1))  # one scale for every agent: teams differ in size from iteration to iteration

    def resumed_optim(self, tc: TrainConfig) -> torch.optim.Optimizer:
        """The actor's optimiser whose state --resume restores: the learner's after the warm start."""
        return {"es": self.es_optim, "dagger": self.imitation_optim}.get(tc.frontier.frontier_learner, self.optim)


@dataclass
class Iteration:
    """One iteration's setting: its index, team and map size, world, maps and generators."""

    it: int
    team: int
    grid: int
    world: EnvConfig
    cases: list
    gen: torch.Generator

    def label(self, learner: str) -> str:
        return f"{learner} N={self.team} G={self.grid}"


def dagger_beta(tc: TrainConfig, it: int) -> float:
    """The oracle's share of the acting in DAgger iteration `it`: dagger_beta at the first, falling linearly to 0
    over dagger_decay iterations."""
    k = it - tc.frontier.imitation_iterations
    return tc.frontier.dagger_beta * max(0.0, 1.0 - k / tc.frontier.dagger_decay)


def dagger_iteration(tc: TrainConfig, pool, learners: Learners, step: Iteration,
                     buffer: deque[Samples]) -> tuple[dict, int, str]:
    """One DAgger step: the worlds rolled out by the actor (the oracle acting for a share beta of the rows), every
    state labelled with the oracle's choice, the labelled samples added to the latest dagger_buffer iterations'
    and the actor fitted on them all (cross-entropy). The critic is not trained: DAgger has no use for it."""
    beta = dagger_beta(tc, step.it)
    t0 = time.perf_counter()
    rollout = collect_shards(pool, tc, step.world, learners.actor, step.cases, step.gen, False, beta)
    t1 = time.perf_counter()
    buffer.append(imitation_samples(rollout))
    merged = cast(Samples, tuple(torch.cat(part) for part in zip(*buffer)))
    metrics = imitation_fit(learners.actor, learners.imitation_optim, merged, tc, tc.frontier.dagger_epochs,
                            max(1, math.ceil(len(merged[3]) / DAGGER_MINIBATCH)))
    t2 = time.perf_counter()
    samples = int(rollout.alive.sum()) * step.team
    labels = cast(torch.Tensor, rollout.labels)
    alive = rollout.alive[:, :, None].expand_as(labels)
    metrics.update(rollout.stats)
    metrics.update({"charts/dagger_beta": beta, "charts/dagger_samples": len(merged[3]),
                    "charts/label_agreement": float((labels == rollout.choices)[alive].float().mean()),
                    "charts/rollout_samples_per_s": samples / (t1 - t0),
                    "charts/update_samples_per_s": len(merged[3]) * tc.frontier.dagger_epochs / (t2 - t1)})
    return metrics, samples, step.label("dagger") + f" steps/ep {rollout.stats['charts/episode_steps']:.0f}"


def es_iteration(tc: TrainConfig, pool, learners: Learners, step: Iteration) -> tuple[dict, int, str]:
    """One ES step on the preference term: (metrics, samples, progress label)."""
    metrics = es_update(pool, step.world, learners.actor, learners.es_optim, step.cases, step.gen, tc)
    samples = int(metrics["charts/es_steps_mean"] * iteration_worlds(tc, step.it) * step.team)
    return metrics, samples, step.label("es") + f" return {metrics['charts/es_return_mean']:.2f}"


def rollout_iteration(tc: TrainConfig, pool, learners: Learners, step: Iteration) -> tuple[dict, int, str]:
    """One rollout (the teacher's in the warm start, else the actor's), then the warm start's imitation or
    HAPPO's sequential update of the actor, and the critic: (metrics, samples, progress label)."""
    imitating, n = step.it < tc.frontier.imitation_iterations, step.team
    t0 = time.perf_counter()
    rollout = collect_shards(pool, tc, step.world, learners.actor, step.cases, step.gen, imitating)
    t1 = time.perf_counter()
    T = len(rollout.choices)
    with torch.no_grad():
        values = learners.vnorm.denormalize(learners.critic(*rollout.critic_inputs(slice(0, T + 1))).unsqueeze(-1))
    values = values[..., 0].view(T + 1, tc.run.num_worlds, n)
    adv, returns = gae(rollout.rewards, rollout.alive, rollout.terminal, values, tc.happo.gamma, tc.happo.gae_lambda)
    if tc.frontier.hold_steps and not imitating:  # held targets: the actor's advantages over its decisions
        adv = macro_gae(rollout.rewards, rollout.alive, rollout.terminal, values, rollout.choices != HOLD_CHOICE,
                        tc.happo.gamma, tc.happo.gae_lambda)
    if imitating:
        metrics = imitation_update(learners.actor, learners.imitation_optim, rollout, tc)
    else:
        order = agent_order(tc.run.seed, step.it, n)
        metrics = happo_actor_updates([learners.actor] * n, [learners.optim] * n,
                                      partial(agent_samples, rollout, adv), tc, order, learners.anchor)
        metrics["charts/agent_order"] = "".join(map(str, order))
    alive = rollout.alive.reshape(-1)
    inputs = tuple(x.view(T * tc.run.num_worlds, *x.shape[1:])[alive] for x in rollout.critic_inputs(slice(0, T)))
    metrics.update(critic_update(learners.critic, learners.critic_optim, learners.vnorm, inputs,
                                 returns.reshape(-1, n)[alive], tc))
    t2 = time.perf_counter()
    samples = int(rollout.alive.sum()) * n
    metrics.update(rollout.stats)
    metrics.update({"charts/rollout_samples_per_s": samples / (t1 - t0),
                    "charts/update_samples_per_s": samples * tc.happo.epochs / (t2 - t1)})
    label = step.label("imitation" if imitating else "happo")
    return metrics, samples, label + f" steps/ep {rollout.stats['charts/episode_steps']:.0f}"


def train_frontier(tc: TrainConfig, log=print) -> Path:
    """The trainer loop: each iteration draws its setting and runs the learner of its stage (the warm start's
    imitation, then HAPPO or ES), validates and checkpoints on their intervals; `--resume` continues a run."""
    tc.validate()
    if tc.policy.action_space != "frontier":
        raise ValueError(f"train_frontier trains --action-space frontier, got {tc.policy.action_space!r}")
    torch.set_num_threads(tc.run.threads)
    torch.manual_seed(tc.run.seed)
    out, cfg = Path(tc.run.out), tc.env
    learners = Learners.build(tc)
    actor, critic, vnorm = learners.actor, learners.critic, learners.vnorm
    resumed = learners.resumed_optim(tc)
    start_it, wall_before = start_or_resume(tc, out, [actor], critic, [resumed], learners.critic_optim, vnorm, log)
    settings = [(n, g) for n in tc.sizes("team_sizes") for g in tc.sizes("grid_sizes")]
    iterations = num_iterations(tc)
    note_rounding(tc, iterations, sum(iteration_env_steps(tc, it) for it in range(iterations)), log)
    pool = make_pool(tc.run.workers, tc.run.ray_address, log, on_change=partial(write_workers, out))
    val_cases = validation_maps(cfg, tc.run.eval_maps)
    logger = MetricsLog(out / "logs", tc.run.log_tensorboard, resume_from=start_it)
    t_start = time.perf_counter()
    latest_eval = "-"
    env_steps = sum(iteration_env_steps(tc, i) for i in range(start_it))
    dagger_buffer: deque[Samples] = deque(maxlen=tc.frontier.dagger_buffer)
    if tc.happo.kl_coef and start_it >= tc.frontier.imitation_iterations:  # --resume: the anchor the run had
        with torch.random.fork_rng():  # building the networks draws from the RNG state the resume restored
            warm, _critic, _meta = load_model(out / WARM_START)
        learners.anchor = cast(FrontierActor, warm[0]).requires_grad_(False)
    if start_it and tc.frontier.frontier_learner == "dagger":  # --resume fits on the samples the run had
        dagger_buffer.extend(samples_from_tensors(cast(tuple, load_training_state(out))[0]))
    try:
        for it in range(start_it, iterations):
            t0 = time.perf_counter()
            rng = seeds.iteration_rng(tc.run.seed, it, seeds.TRAIN_SETTING)
            n, g = settings[int(rng.integers(len(settings)))]
            world = cfg.replace(num_agents=n, grid_size=g)
            gen = iteration_generators(tc.run.seed, it)
            step = Iteration(it, n, g, world, training_maps(tc.run.seed, it, world, tc.run.num_worlds), gen)
            env_steps += iteration_env_steps(tc, it)
            if is_es_iteration(tc, it):
                learner = es_iteration
            elif tc.frontier.frontier_learner == "dagger" and it >= tc.frontier.imitation_iterations:
                learner = partial(dagger_iteration, buffer=dagger_buffer)
            else:
                learner = rollout_iteration
            metrics, samples, kind = learner(tc, pool, learners, step)
            t2 = time.perf_counter()
            metrics.update({"charts/team_size": n, "charts/grid_size": g, "charts/env_steps": env_steps,
                            "charts/imitating": it < tc.frontier.imitation_iterations,
                            "charts/worker_restarts": pool.restarts, "charts/worker_bytes_out": pool.bytes_out,
                            "charts/worker_bytes_in": pool.bytes_in})
            if learner is es_iteration:
                metrics["charts/rollout_samples_per_s"] = samples / (t2 - t0)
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
                tensors = training_tensors([actor], critic, [resumed], learners.critic_optim, vnorm)
                save_training_state(out, it, {**tensors, **samples_tensors(dagger_buffer)},
                                    {"wall_clock_s": wall, "config": asdict(tc)})
                write_model(out, [actor], critic, meta)
            if it + 1 == tc.frontier.imitation_iterations < iterations:  # kept beside the final weights
                meta = model_meta(tc, FRONTIER_LAYOUT, it + 1, env_steps, wall, "greedy", action_space="frontier",
                                  team_sizes=tc.sizes("team_sizes"), grid_sizes=tc.sizes("grid_sizes"),
                                  critic=tc.policy.critic, **tc.candidate_rules().as_meta())
                write_model(out / WARM_START, [actor], critic, {**meta, "stage": "the imitation warm start"})
                if tc.happo.kl_coef:
                    learners.freeze_anchor()
                log(f"wrote the warm start (iteration {it + 1}) to {out / WARM_START}: a model folder of its own")
    finally:
        pool.close()
    progress(None)
    logger.close()
    return out
