"""HAPPO (Zhong et al., JMLR 2024; Eqs. 2-4 of the paper) for D-MARL, readable top to bottom.

One iteration: reset B worlds on fresh training maps, roll every world out for T = horizon steps with the
current actors (sampled actions), compute per-agent GAE advantages with the shared critic (one value head
per agent, as the rewards are per agent), then update the actors one after another in a random order,
carrying the correction factor M from agent to agent (`happo_actor_updates`, Eqs. 2-3), and finally the
critic (Eq. 4). Checkpoints are written atomically and `--resume` continues the same run.
"""

import csv
import math
import shutil
import sys
import time
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch
from torch import nn

from dmarl_msgs_py.fileio import atomic_write
from dmarl_sim.actions import COMM, NUM_ACTIONS, NUM_MOVES, STAY
from dmarl_sim.batch_env import BatchEnv
from dmarl_sim.config import EnvConfig
from dmarl_sim.evaluation import evaluate
from dmarl_sim.testmaps import MapCase, generated_case

from .checkpoint import (
    load_training_state,
    restore_training_tensors,
    save_training_state,
    training_tensors,
    write_model,
)
from .features import ObsLayout, critic_dim, critic_features
from .networks import Actor, Critic
from .policy import AgentMemory, LearnedPolicy, act
from .train_config import TrainConfig

VALIDATION_NAMESPACE = 0x0A11_DA7E  # validation maps: neither test maps nor training maps


class ValueNorm:
    """Running mean/std of the value targets, per agent (PopArt-style normalisation without the rescale)."""

    def __init__(self, n: int, beta: float = 0.999):
        self.beta = beta
        self.mean = torch.zeros(n, dtype=torch.float64)
        self.sq = torch.zeros(n, dtype=torch.float64)
        self.debias = torch.zeros(1, dtype=torch.float64)

    def update(self, x: torch.Tensor) -> None:  # x: (S, N)
        x = x.double()
        self.mean = self.beta * self.mean + (1 - self.beta) * x.mean(0)
        self.sq = self.beta * self.sq + (1 - self.beta) * (x**2).mean(0)
        self.debias = self.beta * self.debias + (1 - self.beta)

    def stats(self) -> tuple[torch.Tensor, torch.Tensor]:
        mean = self.mean / self.debias.clamp(min=1e-5)
        var = (self.sq / self.debias.clamp(min=1e-5) - mean**2).clamp(min=1e-2)
        return mean.float(), var.sqrt().float()

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        mean, std = self.stats()
        return (x - mean) / std

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        mean, std = self.stats()
        return x * std + mean


def seed_iteration(seed: int, iteration: int) -> torch.Generator:
    """The random streams of one iteration, from the run's seed and the iteration alone (so --resume replays
    them): seeds torch's global generator (minibatch order) and returns the rollout's action generator."""
    torch.manual_seed(int(np.random.SeedSequence([seed, iteration, 2]).generate_state(1)[0]))
    return torch.Generator().manual_seed(int(np.random.SeedSequence([seed, iteration, 1]).generate_state(1)[0]))


def training_maps(seed: int, iteration: int, cfg: EnvConfig, count: int) -> list[MapCase]:
    """Fresh maps and starts for one iteration, from SeedSequence([seed, iteration]) (never test maps)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, iteration]))
    return [generated_case(rng, cfg, f"train_{iteration}_{i}") for i in range(count)]


def validation_maps(cfg: EnvConfig, count: int) -> list[MapCase]:
    return [generated_case(np.random.default_rng(np.random.SeedSequence([VALIDATION_NAMESPACE, i])), cfg, f"val_{i}")
            for i in range(count)]


@dataclass
class Rollout:
    feats: torch.Tensor  # (T, B, N, D) actor inputs
    masks: torch.Tensor  # (T, B, N, NUM_ACTIONS) bool
    actions: torch.Tensor  # (T, B, N)
    logp: torch.Tensor  # (T, B, N) log pi_old(a|o)
    rewards: torch.Tensor  # (T, B, N)
    states: torch.Tensor  # (T+1, B, Ds) critic inputs
    alive: torch.Tensor  # (T, B) the world had not finished before step t
    terminal: torch.Tensor  # (T, B) the world terminated (coverage reached) at step t
    stats: dict


def collect(env: BatchEnv, actors: list[Actor], layout: ObsLayout, tc: TrainConfig, cases: list[MapCase],
            gen: torch.Generator) -> Rollout:
    B, N, T = env.num_worlds, env.num_agents, tc.env.horizon
    obs = env.reset(maps=[c.grid for c in cases], starts=[c.starts for c in cases])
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
    done = np.zeros(B, dtype=bool)
    counts = np.zeros(3)
    coverage_at_end = np.zeros(B)
    ep_reward = np.zeros(B)
    for t in range(T):
        states[t] = torch.from_numpy(critic_features(env.state()[:, 0], env.pos, env.unknown_in_global, env.t,
                                                     T, layout.coarse))
        step_actions = np.zeros((B, N), dtype=np.int64)
        for k, actor in enumerate(actors):
            u = torch.rand(B, generator=gen, dtype=torch.float64).numpy()
            d = act(actor, layout, obs.maps[:, k], obs.position[:, k], memory[k], obs.action_mask[:, k], u,
                    tc.masks, N)
            feats[t, :, k], masks[t, :, k] = d.features, d.mask
            actions[t, :, k] = torch.from_numpy(d.actions)
            logp[t, :, k] = d.log_prob
            step_actions[:, k] = d.actions
        live = ~done
        alive[t] = torch.from_numpy(live)
        la = step_actions[live]
        counts += [(la < NUM_MOVES).sum(), (la == STAY).sum(), (la == COMM).sum()]
        obs, rew, term, trunc, info = env.step(np.where(done[:, None], STAY, step_actions))
        for k in range(N):
            memory[k].visit(env.pos[:, k])
        rewards[t] = torch.from_numpy(rew * live[:, None])
        ep_reward += rew.mean(1) * live
        terminal[t] = torch.from_numpy(term & live)
        if t == T - 1 or (term & live).any():
            coverage_at_end = np.where(live, env.coverage, coverage_at_end)
        done |= term | trunc
    states[T] = torch.from_numpy(critic_features(env.state()[:, 0], env.pos, env.unknown_in_global, env.t,
                                                 T, layout.coarse))
    total = max(1, counts.sum())
    stats = {
        "charts/episode_reward": float(ep_reward.mean()),
        "charts/coverage_at_horizon": float(coverage_at_end.mean()),
        "charts/share_move": counts[0] / total, "charts/share_stay": counts[1] / total,
        "charts/share_comm": counts[2] / total,
        "charts/collisions_per_episode": float(env.collisions.mean()),
        "charts/success_rate": float(terminal.any(0).float().mean()),
    }
    return Rollout(feats, masks, actions, logp, rewards, states, alive, terminal, stats)


def gae(rollout: Rollout, values: torch.Tensor, gamma: float, lam: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-agent advantages and returns. values: (T+1, B, N) denormalised. A terminated world's next value is 0;
    the last step bootstraps from V(s_T) (truncation)."""
    T = rollout.rewards.shape[0]
    adv = torch.zeros_like(rollout.rewards)
    last = torch.zeros_like(rollout.rewards[0])
    for t in reversed(range(T)):
        nonterminal = (~rollout.terminal[t]).float()[:, None]
        next_alive = rollout.alive[t + 1].float()[:, None] if t + 1 < T else torch.ones_like(nonterminal)
        delta = rollout.rewards[t] + gamma * values[t + 1] * nonterminal - values[t]
        last = delta + gamma * lam * nonterminal * next_alive * last
        adv[t] = last
    return adv, adv + values[:-1]


FACTOR_CLAMP = 10.0  # bounds M so one agent's large ratio cannot swamp the next agents' objectives


def correction_factor(factor: torch.Tensor, new_logp: torch.Tensor, old_logp: torch.Tensor) -> torch.Tensor:
    """Eq. 3: M^{i_1:k+1} = (pi_new^{i_k} / pi_old^{i_k}) M^{i_1:k}, per sample, clamped to [0, FACTOR_CLAMP]."""
    return factor * torch.exp(new_logp - old_logp).clamp(0.0, FACTOR_CLAMP)


@dataclass
class AgentSamples:
    """Agent k's alive samples of one rollout, as the actor update needs them."""

    inputs: tuple[torch.Tensor, ...]  # actor inputs, each (S, ...)
    mask: torch.Tensor | None  # (S, A) bool, or None when masks are off
    actions: torch.Tensor  # (S,) chosen action (or choice) index
    old_logp: torch.Tensor  # (S,) log pi_old
    adv: torch.Tensor  # (S,) advantages (normalised here)


def agent_samples(rollout: Rollout, adv: torch.Tensor, k: int, use_masks: bool) -> AgentSamples:
    """Agent k's alive samples of a primitive-action rollout."""
    alive = rollout.alive.reshape(-1)
    return AgentSamples((rollout.feats[:, :, k].reshape(-1, rollout.feats.shape[-1])[alive],),
                        rollout.masks[:, :, k].reshape(-1, NUM_ACTIONS)[alive] if use_masks else None,
                        rollout.actions[:, :, k].reshape(-1)[alive], rollout.logp[:, :, k].reshape(-1)[alive],
                        adv[:, :, k].reshape(-1)[alive])


def happo_actor_updates(actors, optims, samples_of, tc: TrainConfig, order: np.ndarray) -> dict:
    """Sequential HAPPO update. The agent order is a random permutation each iteration; the correction factor
    M (Eq. 3) starts at 1 and is multiplied by each updated agent's ratio pi_new/pi_old before the next agent
    optimises its clipped objective (Eq. 2) on M * A. `samples_of(k)` gives agent k's AgentSamples; `actors[k]`
    may be one shared network for every k (the frontier policy), updated k after k in the same order."""
    factor: torch.Tensor | None = None
    losses, entropies, clipfracs = [], [], []
    for k in order:
        s = samples_of(k)
        S = len(s.actions)
        factor = torch.ones(S) if factor is None else factor
        A = (s.adv - s.adv.mean()) / (s.adv.std() + 1e-8)
        for _ in range(tc.epochs):
            perm = torch.randperm(S)
            for mb in perm.chunk(tc.minibatches):
                logits = actors[k](*(x[mb] for x in s.inputs), None if s.mask is None else s.mask[mb])
                logp_all = torch.log_softmax(logits, -1)
                new = logp_all.gather(1, s.actions[mb, None]).squeeze(1)
                ratio = torch.exp(new - s.old_logp[mb])
                surr = torch.min(ratio * A[mb], torch.clamp(ratio, 1 - tc.clip, 1 + tc.clip) * A[mb])
                entropy = -(logp_all.exp() * logp_all).sum(-1).mean()
                loss = -(factor[mb] * surr).mean() - tc.ent_coef * entropy
                optims[k].zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(actors[k].parameters(), tc.max_grad_norm)
                optims[k].step()
                losses.append(loss.item())
                entropies.append(entropy.item())
                clipfracs.append(((ratio - 1).abs() > tc.clip).float().mean().item())
        with torch.no_grad():
            logits = actors[k](*s.inputs, s.mask)
            new_all = torch.log_softmax(logits, -1).gather(1, s.actions[:, None]).squeeze(1)
            factor = correction_factor(factor, new_all, s.old_logp)
    return {"losses/policy": float(np.mean(losses)), "losses/entropy": float(np.mean(entropies)),
            "losses/clipfrac": float(np.mean(clipfracs)), "losses/factor_std": float(factor.std())}


def critic_update(critic, optim, vnorm: ValueNorm, inputs: tuple[torch.Tensor, ...], target: torch.Tensor,
                  tc: TrainConfig) -> dict:
    """Eq. 4 on normalised returns. inputs: the critic's inputs, each (S, ...); target: (S, N) returns."""
    vnorm.update(target.reshape(-1, vnorm.mean.shape[0]))
    target_n = vnorm.normalize(target)
    vl = []
    for _ in range(tc.epochs):
        for mb in torch.randperm(len(target)).chunk(tc.minibatches):
            loss = ((critic(*(x[mb] for x in inputs)) - target_n[mb]) ** 2).mean()
            optim.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(critic.parameters(), tc.max_grad_norm)
            optim.step()
            vl.append(loss.item())
    return {"losses/value": float(np.mean(vl))}


RESUME_MAY_CHANGE = ("total_steps", "resume", "overwrite", "threads", "command", "eval_at_end", "log_tensorboard",
                     "eval_interval", "checkpoint_interval", "out")


def check_resumable(tc: TrainConfig, saved: dict) -> None:
    """--resume continues the same run: every setting that shapes it must equal the checkpoint's (ValueError
    names the first that differs); only the budget and bookkeeping (RESUME_MAY_CHANGE) may change."""
    now = asdict(tc)

    def flat(d: dict, prefix: str = "") -> dict:
        out = {}
        for k, v in d.items():
            out.update(flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
        return out

    now_flat, saved_flat = flat(now), flat(saved)
    for key, value in now_flat.items():
        if key.split(".")[0] in RESUME_MAY_CHANGE:
            continue
        if key not in saved_flat:
            raise ValueError(f"--resume: the checkpoint does not record {key}; it was made by another version")
        if saved_flat[key] != value:
            raise ValueError(f"--resume: the checkpoint was trained with {key}={saved_flat[key]!r}, not {value!r}")


def model_meta(tc: TrainConfig, cfg: EnvConfig, layout: ObsLayout, iteration: int, steps: int, wall: float) -> dict:
    return {
        "env": cfg.to_dict(), "reward_case": cfg.reward_case, "num_agents": cfg.num_agents,
        "layout": layout.to_dict(), "masks": tc.masks, "hidden": tc.hidden, "eval_mode": "sample",
        "train": {**asdict(tc), "iterations": iteration, "env_steps": steps, "wall_clock_s": round(wall, 1)},
        "seed": tc.seed,
    }


def start_or_resume(tc: TrainConfig, out: Path, actors, critic, optims, critic_optim, vnorm: ValueNorm,
                    log=print) -> tuple[int, float]:
    """A fresh run refuses a folder that holds a model or run unless --overwrite (then drops its old states);
    --resume restores the newest complete checkpoint into the given networks, optimisers and normaliser after
    checking the config. Returns (first iteration, wall-clock already spent)."""
    if not tc.resume:
        held = [name for name in ("config.json", "checkpoints") if (out / name).exists()]
        if held and not tc.overwrite:
            raise ValueError(f"--out {out} already holds a model or training run ({', '.join(held)}); "
                             "continue it with --resume, or replace it with --overwrite")
        if held:
            shutil.rmtree(out / "checkpoints", ignore_errors=True)  # a fresh run keeps none of the old states
        return 0, 0.0
    loaded = load_training_state(out)
    if loaded is None:
        raise ValueError(f"--resume: no complete checkpoint in {out}/checkpoints")
    tensors, state = loaded
    check_resumable(tc, state.get("config", {}))
    restore_training_tensors(tensors, actors, critic, optims, critic_optim, vnorm)
    start_it = state["iteration"] + 1
    log(f"resuming {out} at iteration {start_it}")
    return start_it, state["wall_clock_s"]


def train(tc: TrainConfig, log=print) -> Path:
    tc.validate()
    if tc.action_space == "frontier":
        from .train_frontier import train_frontier

        return train_frontier(tc, log)
    torch.set_num_threads(tc.threads)
    torch.manual_seed(tc.seed)
    out = Path(tc.out)
    cfg = tc.env
    layout = ObsLayout(kind=tc.layout, memory=tc.memory)
    N, size = cfg.num_agents, cfg.grid_size
    actors = [Actor(layout, size, size, tc.hidden) for _ in range(N)]
    critic = Critic(critic_dim(N, layout.coarse), N, tc.hidden)
    optims = [torch.optim.Adam(a.parameters(), lr=tc.lr, eps=1e-5) for a in actors]
    critic_optim = torch.optim.Adam(critic.parameters(), lr=tc.critic_lr, eps=1e-5)
    vnorm = ValueNorm(N)
    start_it, wall_before = start_or_resume(tc, out, actors, critic, optims, critic_optim, vnorm, log)
    iterations = math.ceil(tc.total_steps / (tc.num_worlds * cfg.horizon))
    env = BatchEnv(cfg, tc.num_worlds, autoreset=False)
    val_cases = validation_maps(cfg, tc.eval_maps)
    logger = MetricsLog(out / "logs", tc.log_tensorboard, resume_from=start_it)
    t_start = time.perf_counter()
    latest_eval = "-"
    for it in range(start_it, iterations):
        t0 = time.perf_counter()
        gen = seed_iteration(tc.seed, it)
        rollout = collect(env, actors, layout, tc, training_maps(tc.seed, it, cfg, tc.num_worlds), gen)
        t1 = time.perf_counter()
        with torch.no_grad():
            values = vnorm.denormalize(critic(rollout.states))
        adv, returns = gae(rollout, values, tc.gamma, tc.gae_lambda)
        order = np.random.default_rng([tc.seed, it, 3]).permutation(N)
        samples_of = partial(agent_samples, rollout, adv, use_masks=tc.masks)
        metrics = happo_actor_updates(actors, optims, samples_of, tc, order)
        alive = rollout.alive.reshape(-1)
        states = rollout.states[:-1].reshape(-1, rollout.states.shape[-1])[alive]
        metrics.update(critic_update(critic, critic_optim, vnorm, (states,), returns.reshape(-1, N)[alive], tc))
        t2 = time.perf_counter()
        steps = (it + 1) * tc.num_worlds * cfg.horizon
        samples = int(rollout.alive.sum()) * N
        metrics.update(rollout.stats)
        metrics.update({"charts/env_steps": steps, "charts/rollout_samples_per_s": samples / (t1 - t0),
                        "charts/update_samples_per_s": samples * tc.epochs / (t2 - t1),
                        "charts/agent_order": "".join(map(str, order))})
        if (it + 1) % tc.eval_interval == 0 or it + 1 == iterations:
            policy = LearnedPolicy(actors, layout, cfg, mode="sample", seed=0, use_masks=tc.masks)
            res = evaluate(policy, cfg.replace(horizon=tc.eval_horizon), val_cases, record=None)
            at_t = [c[min(cfg.horizon, len(c) - 1)] for c in res["coverage_curves"]]
            metrics.update({"eval/robustness": res["robustness"], "eval/mean_steps": res["n_steps"]["mean"],
                            "eval/coverage_at_train_horizon": float(np.mean(at_t)),
                            "eval/share_comm": res["action_shares"]["comm"]})
            latest_eval = f"val steps {res['n_steps']['mean']:.0f} robust {res['robustness']:.2f}"
        wall = wall_before + time.perf_counter() - t_start
        logger.write(it, metrics)
        _progress(it + 1, iterations, steps, tc.num_worlds * cfg.horizon / (t2 - t0), metrics, latest_eval)
        if (it + 1) % tc.checkpoint_interval == 0 or it + 1 == iterations:
            meta = model_meta(tc, cfg, layout, it + 1, steps, wall)
            save_training_state(out, it, training_tensors(actors, critic, optims, critic_optim, vnorm),
                                {"wall_clock_s": wall, "config": asdict(tc)})
            write_model(out, actors, critic, meta)
    sys.stderr.write("\n")
    logger.close()
    return out


def _progress(it: int, total: int, steps: int, sps: float, m: dict, latest_eval: str) -> None:
    width = 24
    filled = int(width * it / total)
    sys.stderr.write(
        f"\r[{'#' * filled}{'.' * (width - filled)}] it {it}/{total} steps {steps} {sps:.0f} steps/s "
        f"cov@T {m['charts/coverage_at_horizon']:.2f} comm {m['charts/share_comm']:.2f} | {latest_eval}   "
    )
    sys.stderr.flush()


class MetricsLog:
    """CSV (always) and TensorBoard (if installed) logs of every iteration's metrics."""

    def __init__(self, folder: Path, tensorboard: bool, resume_from: int = 0):
        folder.mkdir(parents=True, exist_ok=True)
        self.path = folder / "metrics.csv"
        self.rows: list[dict] = []
        if resume_from and self.path.exists():  # drop rows past the checkpoint we resume from
            with self.path.open() as fh:
                self.rows = [r for r in csv.DictReader(fh) if int(r["iteration"]) < resume_from]
        elif self.path.exists():
            self.path.unlink()
        self.tb = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.tb = SummaryWriter(str(folder))
            except ImportError:
                self.tb = None

    def write(self, it: int, metrics: dict) -> None:
        row = {"iteration": it, **metrics}
        self.rows.append(row)
        keys: list[str] = []
        for r in self.rows:
            keys += [k for k in r if k not in keys]
        lines = [",".join(keys)] + [",".join(str(r.get(k, "")) for k in keys) for r in self.rows]
        atomic_write(self.path, ("\n".join(lines) + "\n").encode())
        if self.tb is not None:
            for k, v in metrics.items():
                if isinstance(v, (int, float)):
                    self.tb.add_scalar(k, v, int(metrics.get("charts/env_steps", it)))

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()
