"""The imitation warm start: cross-entropy of the frontier actor on the teacher's choices (label-smoothed over the
allowed choices, so that the policy stays stochastic enough for what comes after); DAgger fits the same loss on
the oracle's labels of the actor's own states."""


from __future__ import annotations

from typing import cast

import numpy as np
import torch
from torch import nn

from .frontier_rollout import FrontierRollout
from .train_config import TrainConfig

IMITATION_SMOOTHING = 0.1  # keeps the warm-started policy stochastic enough for HAPPO to explore other choices
IMITATION_LR = 1e-3  # the warm start's own Adam (supervised: a larger step than HAPPO's)
IMITATION_EPOCHS = 8


Samples = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]  # feats, context, mask, target choice


def imitation_samples(r: FrontierRollout) -> Samples:
    """Every agent's alive samples of a rollout with their target: the oracle's label where the rollout has them
    (DAgger), else the choice carried out (the teacher acted)."""
    T = len(r.choices)
    alive = r.alive[:, :, None].expand(-1, -1, r.choices.shape[2]).reshape(-1)
    target = r.choices if r.labels is None else r.labels
    return (r.feats[:T].flatten(0, 2)[alive], r.context[:T].flatten(0, 2)[alive], r.masks[:T].flatten(0, 2)[alive],
            target.reshape(-1)[alive])


def imitation_fit(actor, optim, samples: Samples, tc: TrainConfig, epochs: int, minibatches: int) -> dict:
    """Cross-entropy of the actor on the samples' targets, label-smoothed over the allowed choices: `epochs`
    passes, each in `minibatches` random minibatches."""
    feats, context, mask, target = samples
    losses, hits = [], []
    for _ in range(epochs):
        for mb in torch.randperm(len(target)).chunk(minibatches):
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


def imitation_update(actor, optim, r: FrontierRollout, tc: TrainConfig) -> dict:
    """Cross-entropy of the actor on the teacher's choices (every agent's alive samples)."""
    return imitation_fit(actor, optim, imitation_samples(r), tc, IMITATION_EPOCHS, tc.happo.minibatches)


SAMPLE_PARTS = ("feats", "context", "mask", "target")


def samples_tensors(buffer) -> dict[str, torch.Tensor]:
    """The DAgger data set (a sequence of Samples, oldest first) as named tensors for the training state, so that
    --resume fits on the same samples as the uninterrupted run."""
    return {f"dagger.{i:04d}.{name}": part.contiguous() for i, samples in enumerate(buffer)
            for name, part in zip(SAMPLE_PARTS, samples)}


def samples_from_tensors(tensors: dict[str, torch.Tensor]) -> list[Samples]:
    """The inverse of `samples_tensors` (no DAgger samples in the state: an empty list)."""
    count = len({name.split(".")[1] for name in tensors if name.startswith("dagger.")})
    return [cast(Samples, tuple(tensors[f"dagger.{i:04d}.{name}"] for name in SAMPLE_PARTS)) for i in range(count)]
