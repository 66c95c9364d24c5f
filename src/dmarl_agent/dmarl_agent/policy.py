"""Trained actors as a policy: the same code acts in evaluation (vectorized over worlds) and in the agent
node (one world, one agent). Each agent keeps its own memory (visit counts, last action) and its own
random stream, seeded from (seed, world, agent), so a sampled run is reproducible in and out of process."""

from pathlib import Path

import numpy as np
import torch

from dmarl_sim.batch_env import BatchEnv, BatchObs
from dmarl_sim.config import EnvConfig

from .checkpoint import load_model
from .features import ObsLayout, actor_features
from .networks import Actor

EVAL_MODES = ("sample", "greedy")


def choose(probs: np.ndarray, uniforms: np.ndarray | None) -> np.ndarray:
    """Sample by inverse CDF with the given uniforms (M,), or argmax when None."""
    if uniforms is None:
        return probs.argmax(-1)
    cdf = np.cumsum(probs, axis=-1)
    return np.minimum((cdf < (uniforms * cdf[:, -1])[:, None]).sum(-1), probs.shape[-1] - 1)


class AgentMemory:
    """What one agent remembers of its own past: cells visited and its last action."""

    def __init__(self, num: int, height: int, width: int):
        self.visits = np.zeros((num, height, width), dtype=np.int32)
        self.last_action = np.full(num, -1, dtype=np.int64)

    def visit(self, position: np.ndarray) -> None:
        self.visits[np.arange(len(position)), position[:, 0], position[:, 1]] += 1


class LearnedPolicy:
    """`reset(env)`, `act(obs)`, `observe(info)` over a BatchEnv, one actor per agent."""

    def __init__(self, actors: list[Actor], layout: ObsLayout, name: str = "learned", mode: str = "sample",
                 seed: int = 0, use_masks: bool = True):
        if mode not in EVAL_MODES:
            raise ValueError(f"evaluation mode must be one of {EVAL_MODES}, got {mode!r}")
        self.actors, self.layout, self.name = actors, layout, name
        self.mode, self.seed, self.use_masks = mode, seed, use_masks

    def reset(self, env: BatchEnv) -> None:
        self.env = env
        B, N = env.num_worlds, env.num_agents
        self.memory = [AgentMemory(B, env.height, env.width) for _ in range(N)]
        for k in range(N):
            self.memory[k].visit(env.pos[:, k])
        self.rngs = [[np.random.default_rng([self.seed, b, k]) for k in range(N)] for b in range(B)]

    @torch.no_grad()
    def act(self, obs: BatchObs) -> np.ndarray:
        B, N = obs.position.shape[:2]
        actions = np.zeros((B, N), dtype=np.int64)
        for k, actor in enumerate(self.actors):
            mem = self.memory[k]
            x = actor_features(self.layout, obs.maps[:, k], obs.position[:, k], mem.visits, mem.last_action)
            mask = torch.from_numpy(obs.action_mask[:, k].astype(bool)) if self.use_masks else None
            probs = torch.softmax(actor(torch.from_numpy(x), mask), -1).double().numpy()
            u = None if self.mode == "greedy" else np.array([self.rngs[b][k].random() for b in range(B)])
            actions[:, k] = choose(probs, u)
            mem.last_action = actions[:, k].copy()
        return actions

    def observe(self, info: dict) -> None:
        for k, mem in enumerate(self.memory):
            mem.visit(self.env.pos[:, k])


def load_policy(model_dir: str | Path, seed: int = 0, mode: str | None = None,
                env_cfg: EnvConfig | None = None) -> tuple[LearnedPolicy, EnvConfig]:
    """A model folder as a policy plus its env config; the mode defaults to the one it was evaluated with."""
    actors, _critic, meta = load_model(model_dir, env_cfg)
    cfg = EnvConfig.from_dict(meta["env"])
    layout = ObsLayout(**meta["layout"])
    policy = LearnedPolicy(actors, layout, name=str(model_dir), mode=mode or meta.get("eval_mode", "sample"),
                           seed=seed, use_masks=meta.get("masks", True))
    return policy, cfg
