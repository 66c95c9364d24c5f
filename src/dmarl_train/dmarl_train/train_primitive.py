"""HAPPO on the paper's primitive actions (one actor per agent, a shared critic), readable top to bottom.

One iteration: reset B worlds on fresh training maps, roll every world out for T = horizon steps with the
current actors (sampled actions), compute per-agent GAE advantages with the shared critic (one value head
per agent, as the rewards are per agent), then update the actors one after another in a random order,
carrying the correction factor M from agent to agent (`happo.happo_actor_updates`, Eqs. 2-3), and finally the
critic (Eq. 4). Checkpoints are written atomically and `--resume` continues the same run.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch

from dmarl_agent.checkpoint import save_training_state, training_tensors, write_model
from dmarl_agent.features import ObsLayout, critic_dim, critic_features
from dmarl_agent.networks import Actor, Critic
from dmarl_agent.policy import AgentMemory, LearnedPolicy, act
from dmarl_core.actions import NUM_ACTIONS
from dmarl_core.observation import BatchObs
from dmarl_sim.batch_env import BatchEnv
from dmarl_sim.evaluation import evaluate
from dmarl_sim.rollout import Rollout, action_shares
from dmarl_sim.testmaps import MapCase

from .happo import AgentSamples, ValueNorm, critic_update, gae, happo_actor_updates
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
from .train_config import TrainConfig
from .workers import make_pool, shard_env, shard_generator, shard_network


@dataclass
class PrimitiveRollout:
    feats: torch.Tensor  # (T, B, N, D) actor inputs
    masks: torch.Tensor  # (T, B, N, NUM_ACTIONS) bool
    actions: torch.Tensor  # (T, B, N)
    logp: torch.Tensor  # (T, B, N) log pi_old(a|o)
    rewards: torch.Tensor  # (T, B, N)
    states: torch.Tensor  # (T+1, B, Ds) critic inputs
    alive: torch.Tensor  # (T, B) the world had not finished before step t
    terminal: torch.Tensor  # (T, B) the world terminated (coverage reached) at step t
    episode: np.ndarray  # (B, 3) per world: its agents' mean reward summed over its steps, coverage at its end,
    # collisions
    counts: np.ndarray  # (3,) moves, stays, comms of the live worlds

    @property
    def stats(self) -> dict:
        return {
            "charts/episode_reward": float(self.episode[:, 0].mean()),
            "charts/coverage_at_horizon": float(self.episode[:, 1].mean()),
            **{f"charts/share_{kind}": share for kind, share in action_shares(self.counts).items()},
            "charts/collisions_per_episode": float(self.episode[:, 2].mean()),
            "charts/success_rate": float(self.terminal.any(0).float().mean()),
        }


def merge_rollouts(parts: list[PrimitiveRollout]) -> PrimitiveRollout:
    """The shards of one iteration (`collect` with a Shard each, in world order) as one rollout: every tensor
    spans the horizon, so the shards join along the world axis."""
    if len(parts) == 1:
        return parts[0]

    def cat(name: str) -> torch.Tensor:
        return torch.cat([getattr(p, name) for p in parts], 1)

    return PrimitiveRollout(cat("feats"), cat("masks"), cat("actions"), cat("logp"), cat("rewards"), cat("states"),
                            cat("alive"), cat("terminal"), np.concatenate([p.episode for p in parts]),
                            np.sum([p.counts for p in parts], axis=0))


def collect(env: BatchEnv, actors: list[Actor], layout: ObsLayout, tc: TrainConfig, cases: list[MapCase],
            gen: torch.Generator, shard: Shard | None = None) -> PrimitiveRollout:
    """Roll the worlds of `cases` out with the actors (sampled actions) for the horizon. `shard`: these are
    worlds [first, first + count) of an iteration of `total`; the draws are made for all and cut to them."""
    B, N, T = env.num_worlds, env.num_agents, tc.env.horizon
    shard = shard or Shard.whole(B)
    env.reset(maps=[c.grid for c in cases], starts=[c.starts for c in cases])
    H, W = env.height, env.width
    D = layout.actor_dim(H, W)
    feats = torch.zeros(T, B, N, D)
    masks = torch.ones(T, B, N, NUM_ACTIONS, dtype=torch.bool)
    actions = torch.zeros(T, B, N, dtype=torch.long)
    logp = torch.zeros(T, B, N)
    rewards = torch.zeros(T, B, N)
    states = torch.zeros(T + 1, B, critic_dim(N, layout.coarse))
    alive = torch.zeros(T, B, dtype=torch.bool)
    terminal = torch.zeros(T, B, dtype=torch.bool)
    memory = [AgentMemory(B, H, W) for _ in range(N)]
    for k in range(N):
        memory[k].visit(env.pos[:, k])

    def critic_state() -> torch.Tensor:
        return torch.from_numpy(critic_features(env.state()[:, 0], env.pos, env.unknown_in_global, env.t, T,
                                                layout.coarse))

    def decide(obs: BatchObs, t: int) -> np.ndarray:
        states[t] = critic_state()
        step_actions = np.zeros((B, N), dtype=np.int64)
        for k, actor in enumerate(actors):
            u = shard.rows(torch.rand(shard.total, generator=gen, dtype=torch.float64)).numpy()
            d = act(actor, layout, obs.maps[:, k], obs.position[:, k], memory[k], obs.action_mask[:, k], u,
                    tc.policy.masks, N)
            feats[t, :, k], masks[t, :, k] = d.features, d.mask
            actions[t, :, k] = torch.from_numpy(d.actions)
            logp[t, :, k] = d.log_prob
            step_actions[:, k] = d.actions
        return step_actions

    coverage_at_end = np.zeros(B)
    ep_reward = np.zeros(B)
    rollout = Rollout(env, decide, max_steps=T)
    for step in rollout:
        t, live = step.t, step.live
        for k in range(N):
            memory[k].visit(env.pos[:, k])
        alive[t] = torch.from_numpy(live)
        rewards[t] = torch.from_numpy(step.rewards * live[:, None])
        ep_reward += step.rewards.mean(1) * live
        terminal[t] = torch.from_numpy(step.terminated & live)
        if t == T - 1 or (step.terminated & live).any():
            coverage_at_end = np.where(live, env.coverage, coverage_at_end)
    states[rollout.steps] = critic_state()  # V(s_T) of a world cut at the horizon (the rest terminated)
    episode = np.stack([ep_reward, coverage_at_end, env.collisions.astype(float)], 1)
    return PrimitiveRollout(feats, masks, actions, logp, rewards, states, alive, terminal, episode,
                            rollout.counts.copy())


def collect_shard(cache: dict, tc: TrainConfig, weights: list[dict], gen_state: torch.Tensor, cases: list[MapCase],
                  shard: Shard) -> PrimitiveRollout:
    """`collect` of one shard, in whichever process the pool runs it (`workers.ShardFn`)."""
    layout = ObsLayout(kind=tc.policy.layout, memory=tc.policy.memory)
    size = tc.env.grid_size
    actors = [shard_network(lambda: Actor(layout, size, size, tc.policy.hidden), w) for w in weights]
    return collect(shard_env(cache, tc.env, shard.count), actors, layout, tc, cases, shard_generator(gen_state),
                   shard)


def collect_shards(pool, tc: TrainConfig, actors: list[Actor], cases: list[MapCase],
                   gen: torch.Generator) -> PrimitiveRollout:
    """`collect` of an iteration's worlds in shards of `shard_worlds` on the pool's workers, merged."""
    shards = split_worlds(len(cases), tc.run.shard_worlds)
    return merge_rollouts(pool.map(collect_shard, [(s.take(cases), s) for s in shards],
                                   shared=(tc, [a.state_dict() for a in actors], gen.get_state())))


def agent_samples(rollout: PrimitiveRollout, adv: torch.Tensor, k: int, use_masks: bool) -> AgentSamples:
    """Agent k's alive samples of a primitive-action rollout."""
    alive = rollout.alive.reshape(-1)
    return AgentSamples((rollout.feats[:, :, k].reshape(-1, rollout.feats.shape[-1])[alive],),
                        rollout.masks[:, :, k].reshape(-1, NUM_ACTIONS)[alive] if use_masks else None,
                        rollout.actions[:, :, k].reshape(-1)[alive], rollout.logp[:, :, k].reshape(-1)[alive],
                        adv[:, :, k].reshape(-1)[alive])


def train_primitive(tc: TrainConfig, log=print) -> Path:
    tc.validate()
    if tc.policy.action_space != "primitive":
        raise ValueError(f"train_primitive trains --action-space primitive, got {tc.policy.action_space!r}")
    torch.set_num_threads(tc.run.threads)
    torch.manual_seed(tc.run.seed)
    out = Path(tc.run.out)
    cfg = tc.env
    layout = ObsLayout(kind=tc.policy.layout, memory=tc.policy.memory)
    N, size = cfg.num_agents, cfg.grid_size
    actors = [Actor(layout, size, size, tc.policy.hidden) for _ in range(N)]
    critic = Critic(critic_dim(N, layout.coarse), N, tc.policy.hidden)
    optims = [torch.optim.Adam(a.parameters(), lr=tc.happo.lr, eps=1e-5) for a in actors]
    critic_optim = torch.optim.Adam(critic.parameters(), lr=tc.happo.critic_lr, eps=1e-5)
    vnorm = ValueNorm(N)
    start_it, wall_before = start_or_resume(tc, out, actors, critic, optims, critic_optim, vnorm, log)
    iterations = math.ceil(tc.run.total_steps / (tc.run.num_worlds * cfg.horizon))
    note_rounding(tc, iterations, iterations * tc.run.num_worlds * cfg.horizon, log)
    pool = make_pool(tc.run.workers, tc.run.ray_address, log, on_change=partial(write_workers, out))
    val_cases = validation_maps(cfg, tc.run.eval_maps)
    logger = MetricsLog(out / "logs", tc.run.log_tensorboard, resume_from=start_it)
    t_start = time.perf_counter()
    latest_eval = "-"
    try:
        for it in range(start_it, iterations):
            t0 = time.perf_counter()
            gen = iteration_generators(tc.run.seed, it)
            rollout = collect_shards(pool, tc, actors, training_maps(tc.run.seed, it, cfg, tc.run.num_worlds), gen)
            t1 = time.perf_counter()
            with torch.no_grad():
                values = vnorm.denormalize(critic(rollout.states))
            adv, returns = gae(rollout.rewards, rollout.alive, rollout.terminal, values, tc.happo.gamma,
                               tc.happo.gae_lambda)
            order = agent_order(tc.run.seed, it, N)
            samples_of = partial(agent_samples, rollout, adv, use_masks=tc.policy.masks)
            metrics = happo_actor_updates(actors, optims, samples_of, tc, order)
            alive = rollout.alive.reshape(-1)
            states = rollout.states[:-1].reshape(-1, rollout.states.shape[-1])[alive]
            metrics.update(critic_update(critic, critic_optim, vnorm, (states,), returns.reshape(-1, N)[alive], tc))
            t2 = time.perf_counter()
            steps = (it + 1) * tc.run.num_worlds * cfg.horizon
            samples = int(rollout.alive.sum()) * N
            metrics.update(rollout.stats)
            metrics.update({"charts/env_steps": steps, "charts/rollout_samples_per_s": samples / (t1 - t0),
                            "charts/update_samples_per_s": samples * tc.happo.epochs / (t2 - t1),
                            "charts/agent_order": "".join(map(str, order)), "charts/worker_restarts": pool.restarts,
                            "charts/worker_bytes_out": pool.bytes_out, "charts/worker_bytes_in": pool.bytes_in})
            if (it + 1) % tc.run.eval_interval == 0 or it + 1 == iterations:
                policy = LearnedPolicy(actors, layout, cfg, mode="sample", seed=0, use_masks=tc.policy.masks)
                res = evaluate(policy, cfg.replace(horizon=tc.run.eval_horizon), val_cases, record=None)
                at_t = [c[min(cfg.horizon, len(c) - 1)] for c in res["coverage_curves"]]
                metrics.update({"eval/robustness": res["robustness"], "eval/mean_steps": res["n_steps"]["mean"],
                                "eval/coverage_at_train_horizon": float(np.mean(at_t)),
                                "eval/share_comm": res["action_shares"]["comm"]})
                latest_eval = f"val steps {res['n_steps']['mean']:.0f} robust {res['robustness']:.2f}"
            wall = wall_before + time.perf_counter() - t_start
            logger.write(it, metrics)
            progress(f"{progress_bar(it + 1, iterations)} steps {steps} "
                     f"{tc.run.num_worlds * cfg.horizon / (t2 - t0):.0f} steps/s "
                     f"cov@T {metrics['charts/coverage_at_horizon']:.2f} comm {metrics['charts/share_comm']:.2f} | "
                     f"{latest_eval}")
            if (it + 1) % tc.run.checkpoint_interval == 0 or it + 1 == iterations:
                meta = model_meta(tc, layout.to_dict(), it + 1, steps, wall, "sample", masks=tc.policy.masks)
                save_training_state(out, it, training_tensors(actors, critic, optims, critic_optim, vnorm),
                                    {"wall_clock_s": wall, "config": asdict(tc)})
                write_model(out, actors, critic, meta)
    finally:
        pool.close()
    progress(None)
    logger.close()
    return out


