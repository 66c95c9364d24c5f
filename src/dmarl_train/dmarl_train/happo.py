"""The HAPPO pieces both trainers share (Zhong et al., JMLR 2024; Eqs. 2-4 of the paper): per-agent GAE, the
sequential actor update with its correction factor, the critic update and the value normaliser.

`happo_actor_updates` is the one place that holds HAPPO's agent order and correction factor: agents are updated one
after another in a random permutation, and agent i_{k+1} optimises its clipped objective on M^{i_1:k} * A, where M
is the product of the ratios pi_new / pi_old of the agents updated before it (Eq. 3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from .train_config import TrainConfig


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


def gae(rewards: torch.Tensor, alive: torch.Tensor, terminal: torch.Tensor, values: torch.Tensor, gamma: float,
        lam: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-agent advantages and returns of a rollout of T steps in B worlds. rewards: (T, B, N); alive, terminal:
    (T, B) bool (the world had not finished before step t; it reached the target at step t); values: (T+1, B, N)
    denormalised. A terminated world's next value is 0; the last step bootstraps from V(s_T) (truncation)."""
    T = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    for t in reversed(range(T)):
        nonterminal = (~terminal[t]).float()[:, None]
        next_alive = alive[t + 1].float()[:, None] if t + 1 < T else torch.ones_like(nonterminal)
        delta = rewards[t] + gamma * values[t + 1] * nonterminal - values[t]
        last = delta + gamma * lam * nonterminal * next_alive * last
        adv[t] = last
    return adv, adv + values[:-1]


def macro_gae(rewards: torch.Tensor, alive: torch.Tensor, terminal: torch.Tensor, values: torch.Tensor,
              decision: torch.Tensor, gamma: float, lam: float) -> torch.Tensor:
    """`gae` over macro-actions (an SMDP): agent k decides at the steps where decision[t, b, k] (a held target is
    no decision), and a decision at t lasts the tau steps until k's next decision. Its advantage is
    delta = R + gamma^tau V(next decision) - V(t), R = the rewards of those tau steps discounted from t, plus
    gamma^tau lam x the next decision's advantage. rewards, values, decision as `gae` (values (T+1, B, N));
    returns (T, B, N) advantages, meaningful at the decision steps (0 elsewhere). With a decision at every step
    it is `gae`'s advantage."""
    T = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    pending = torch.zeros_like(rewards[0])  # discounted rewards from t up to the next decision
    discount = torch.ones_like(rewards[0])  # gamma^tau to the next decision
    next_value, next_adv = values[T].clone(), torch.zeros_like(rewards[0])  # the last step bootstraps from V(s_T)
    for t in reversed(range(T)):
        ended = terminal[t][:, None].expand_as(pending)  # nothing after a terminal step
        next_value = torch.where(ended, 0.0, next_value)
        next_adv = torch.where(ended, 0.0, next_adv)
        pending = torch.where(ended, 0.0, pending)
        discount = torch.where(ended, 1.0, discount)
        pending = rewards[t] + gamma * pending
        discount = gamma * discount
        here = decision[t]
        a = pending + discount * next_value - values[t] + discount * lam * next_adv
        adv[t] = torch.where(here, a, 0.0)
        next_value = torch.where(here, values[t], next_value)
        next_adv = torch.where(here, a, next_adv)
        pending = torch.where(here, 0.0, pending)
        discount = torch.where(here, 1.0, discount)
    return adv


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
    chosen: torch.Tensor | None = None  # (S,) bool: the agent drew this action (False: a held macro-action)


def anchor_kl(logp_all: torch.Tensor, anchor_logp: torch.Tensor) -> torch.Tensor:
    """(S,) KL(pi || pi_anchor) per sample from both log-probabilities over the choices (masked choices carry
    probability ~0 under both, so they add nothing)."""
    return (logp_all.exp() * (logp_all - anchor_logp)).sum(-1)


def happo_actor_updates(actors, optims, samples_of, tc: TrainConfig, order: np.ndarray,
                        anchor: nn.Module | None = None) -> dict:
    """Sequential HAPPO update. The agent order is a random permutation each iteration; the correction factor
    M (Eq. 3) starts at 1 and is multiplied by each updated agent's ratio pi_new/pi_old before the next agent
    optimises its clipped objective (Eq. 2) on M * A. `samples_of(k)` gives agent k's AgentSamples; `actors[k]`
    may be one shared network for every k (the frontier policy), updated k after k in the same order. Samples with
    `chosen` False (a step of a held macro-action) keep ratio 1: they enter neither the objective nor M.
    With `anchor` (a frozen network with the actors' inputs: the warm start) and happo.kl_coef > 0 the loss adds
    kl_coef x KL(pi || pi_anchor) on the same samples, so that the update cannot wander far from the anchor."""
    factor: torch.Tensor | None = None
    losses, entropies, clipfracs, kls = [], [], [], []
    for k in order:
        s = samples_of(k)
        S = len(s.actions)
        factor = torch.ones(S) if factor is None else factor
        if s.chosen is None:
            A = (s.adv - s.adv.mean()) / (s.adv.std() + 1e-8)
        else:
            A = torch.where(s.chosen, (s.adv - s.adv[s.chosen].mean()) / (s.adv[s.chosen].std() + 1e-8), 0.0)
        anchor_logp = None  # the anchor's log-probabilities of these samples: fixed, so computed once
        if anchor is not None and tc.happo.kl_coef > 0:
            with torch.no_grad():
                anchor_logp = torch.log_softmax(anchor(*s.inputs, s.mask), -1)
        for _ in range(tc.happo.epochs):
            perm = torch.randperm(S)
            for mb in perm.chunk(tc.happo.minibatches):
                logits = actors[k](*(x[mb] for x in s.inputs), None if s.mask is None else s.mask[mb])
                logp_all = torch.log_softmax(logits, -1)
                new = logp_all.gather(1, s.actions[mb, None]).squeeze(1)
                if s.chosen is not None:
                    new = torch.where(s.chosen[mb], new, s.old_logp[mb])
                ratio = torch.exp(new - s.old_logp[mb])
                surr = torch.min(ratio * A[mb], torch.clamp(ratio, 1 - tc.happo.clip, 1 + tc.happo.clip) * A[mb])
                w = torch.ones(len(mb)) if s.chosen is None else s.chosen[mb].float()
                weight = w / w.sum().clamp(min=1.0)  # the mean over the samples the agent drew
                entropy = -((logp_all.exp() * logp_all).sum(-1) * weight).sum()
                loss = -(factor[mb] * surr * weight).sum() - tc.happo.ent_coef * entropy
                if anchor_logp is not None:
                    kl = (anchor_kl(logp_all, anchor_logp[mb]) * weight).sum()
                    loss = loss + tc.happo.kl_coef * kl
                    kls.append(kl.item())
                optims[k].zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(actors[k].parameters(), tc.happo.max_grad_norm)
                optims[k].step()
                losses.append(loss.item())
                entropies.append(entropy.item())
                clipfracs.append(((ratio - 1).abs() > tc.happo.clip).float().mean().item())
        with torch.no_grad():
            logits = actors[k](*s.inputs, s.mask)
            new_all = torch.log_softmax(logits, -1).gather(1, s.actions[:, None]).squeeze(1)
            if s.chosen is not None:
                new_all = torch.where(s.chosen, new_all, s.old_logp)
            factor = correction_factor(factor, new_all, s.old_logp)
    return {"losses/policy": float(np.mean(losses)), "losses/entropy": float(np.mean(entropies)),
            "losses/clipfrac": float(np.mean(clipfracs)), **({"losses/anchor_kl": float(np.mean(kls))} if kls else {}),
            "losses/factor_std": float(factor.std()) if factor is not None else 0.0}


def critic_update(critic, optim, vnorm: ValueNorm, inputs: tuple[torch.Tensor, ...], target: torch.Tensor,
                  tc: TrainConfig) -> dict:
    """Eq. 4 on normalised returns. inputs: the critic's inputs, each (S, ...); target: (S, N) returns."""
    vnorm.update(target.reshape(-1, vnorm.mean.shape[0]))
    target_n = vnorm.normalize(target)
    vl = []
    for _ in range(tc.happo.epochs):
        for mb in torch.randperm(len(target)).chunk(tc.happo.minibatches):
            loss = ((critic(*(x[mb] for x in inputs)) - target_n[mb]) ** 2).mean()
            optim.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(critic.parameters(), tc.happo.max_grad_norm)
            optim.step()
            vl.append(loss.item())
    return {"losses/value": float(np.mean(vl))}


