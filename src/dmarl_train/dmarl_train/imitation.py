"""The imitation warm start: cross-entropy of the frontier actor on the teacher's choices (label-smoothed over the
allowed choices, so that the policy stays stochastic enough for what comes after)."""


from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .frontier_rollout import FrontierRollout
from .train_config import TrainConfig

IMITATION_SMOOTHING = 0.1  # keeps the warm-started policy stochastic enough for HAPPO to explore other choices
IMITATION_LR = 1e-3  # the warm start's own Adam (supervised: a larger step than HAPPO's)
IMITATION_EPOCHS = 8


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
