"""The experience of the frontier action space: an iteration's worlds rolled out by the shared actor (or the
warm start's teacher), in shards on the pool's workers, merged in world order, and each agent's samples of it."""


from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dmarl_agent.frontier import (
    HOLD_CHOICE,
    MAX_CANDIDATES,
    FrontierActor,
    FrontierMemory,
    candidates,
    choice_mask,
)
from dmarl_agent.frontier_layout import STAY_CHOICE
from dmarl_agent.policy import Draws, FrontierView, act_frontier, carry_out, frontier_options
from dmarl_core.actions import COMM
from dmarl_core.observation import BatchObs
from dmarl_sim.batch_env import BatchEnv
from dmarl_sim.rollout import Rollout, action_shares

from .happo import AgentSamples
from .run import (
    Shard,
    split_worlds,
)
from .teacher import Teacher
from .train_config import TrainConfig
from .workers import shard_env, shard_generator, shard_network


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
    labels: torch.Tensor | None = None  # (T, B, N) the oracle's choice in each state (DAgger), None: not labelled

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
                           np.sum([p.counts for p in parts], axis=0), parts[0].grid_size, team,
                           None if parts[0].labels is None else cat("labels", False))


def collect(env: BatchEnv, actor: FrontierActor, tc: TrainConfig, cases, gen: torch.Generator,
            teacher: bool, shard: Shard | None = None, dagger_beta: float | None = None) -> FrontierRollout:
    """Roll the worlds of `cases` out with the actor (or the teacher). `shard`: these are worlds [first, first +
    count) of an iteration of `total` (a rollout worker's part); the draws are made for all and cut to them.
    `dagger_beta` (DAgger): every state is labelled with the oracle's choice (`dagger_labels`, comm by the
    teacher's rule), and each agent row carries out the label with probability beta, else the actor's greedy
    choice."""
    B, N, T = env.num_worlds, env.num_agents, env.cfg.horizon
    shard = shard or Shard.whole(B)
    env.reset(maps=[c.grid for c in cases], starts=[c.starts for c in cases])
    M = B * N
    memory = FrontierMemory(M, env.height, env.width, tc.candidate_rules())
    memory.assign_headings(np.tile(np.arange(N), B), N)
    feats, context, masks, world = [], [], [], []
    choices, logp, rewards, alive, terminal = [], [], [], [], []
    team: tuple[list, list, list] = ([], [], [])  # the team critic's inputs (tc.policy.critic == "team")

    def note_team() -> None:
        if tc.policy.critic == "team":
            for store, x in zip(team, (env.state(), env.pos, memory.target.reshape(B, N, 2))):
                store.append(torch.from_numpy(x.copy()))

    rule = Teacher(tc.frontier.teacher_target, tc.frontier.teacher_comm_period)
    oracle = Teacher(tc.frontier.dagger_labels, tc.frontier.teacher_comm_period)
    labels: list[torch.Tensor] = []

    def decide(obs: BatchObs, _t: int) -> np.ndarray:
        u = shard.rows(torch.rand(shard.total * N, 2 if dagger_beta is None else 3, generator=gen,
                                  dtype=torch.float64), N).numpy()
        if tc.frontier.shared_draws:  # the world's first agent's choice uniform for all its agents
            u[:, 0] = np.repeat(u[::N, 0], N)
        view, draws = FrontierView.of_batch(obs), Draws(u[:, 0], u[:, 1])
        if dagger_beta is not None:
            options = frontier_options(actor, memory, view, Draws(None, u[:, 1]), env.cfg.comm_cells)
            label = oracle.choices(options.candidates, memory, options.comm_allowed, (env.state(), env.pos))
            own = options.log_probs.argmax(-1).numpy()
            d = carry_out(options, np.where(u[:, 2] < dagger_beta, label, own), memory, view, draws)
            labels.append(torch.from_numpy(label).view(B, N))
        elif teacher:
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
                           rollout.counts.copy(), env.height, tuple(torch.stack(x) for x in team if x),
                           torch.stack(labels) if labels else None)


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


def collect_shard(cache: dict, tc: TrainConfig, cfg, weights: dict, gen_state: torch.Tensor, cases, shard: Shard,
                  teacher: bool, dagger_beta: float | None = None) -> FrontierRollout:
    """`collect` of one shard, in whichever process the pool runs it (`workers.ShardFn`)."""
    actor = shard_network(lambda: FrontierActor(tc.policy.hidden), weights)
    return collect(shard_env(cache, cfg, shard.count), actor, tc, cases, shard_generator(gen_state), teacher, shard,
                   dagger_beta)


def collect_shards(pool, tc: TrainConfig, cfg, actor: FrontierActor, cases, gen: torch.Generator,
                   teacher: bool, dagger_beta: float | None = None) -> FrontierRollout:
    """`collect` of an iteration's worlds in shards of `shard_worlds` on the pool's workers, merged."""
    shards = split_worlds(len(cases), tc.run.shard_worlds)
    return merge_rollouts(pool.map(collect_shard, [(s.take(cases), s, teacher, dagger_beta) for s in shards],
                                   shared=(tc, cfg, actor.state_dict(), gen.get_state())))
