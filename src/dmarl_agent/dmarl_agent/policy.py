"""Actor inference, in one place: the trainer's rollout, evaluation (vectorized over worlds) and the agent
node (one world, one agent) all call `act`, and every model folder is opened by `load_policy`.

Each agent keeps its own memory (visit counts, last action) and its own random stream, seeded from
(seed, world, agent), so a sampled run is reproducible in and out of process."""

from __future__ import annotations

from dataclasses import dataclass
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


@dataclass
class Decision:
    actions: np.ndarray  # (M,) int64 chosen actions
    features: torch.Tensor  # (M, D) actor inputs
    mask: torch.Tensor  # (M, 10) bool action mask as observed
    log_prob: torch.Tensor  # (M,) log pi(a | o) of the chosen actions


@torch.no_grad()
def act(actor: Actor, layout: ObsLayout, maps: np.ndarray, position: np.ndarray, memory: AgentMemory,
        action_mask: np.ndarray, uniforms: np.ndarray | None, use_masks: bool, team_size: int) -> Decision:
    """One agent's choice in M worlds: features from its observation and memory, the masked actor, then an
    inverse-CDF sample with `uniforms` (M,) (argmax when None). Records the action in `memory`.
    maps: (M, 3, H, W) local/global/transmission; position: (M, 2); action_mask: (M, 10)."""
    x = torch.from_numpy(actor_features(layout, maps, position, memory.visits, memory.last_action, team_size))
    mask = torch.from_numpy(np.asarray(action_mask).astype(bool))
    logits = actor(x, mask if use_masks else None)
    probs = torch.softmax(logits, -1).double().numpy()
    actions = choose(probs, uniforms).astype(np.int64)
    log_prob = torch.log_softmax(logits, -1).gather(1, torch.from_numpy(actions)[:, None]).squeeze(1)
    memory.last_action = actions.copy()
    return Decision(actions, x, mask, log_prob)


class LearnedPolicy:
    """`reset(env)`, `act(obs)`, `observe(info)` over a BatchEnv, one actor per agent."""

    def __init__(self, actors: list[Actor], layout: ObsLayout, cfg: EnvConfig, name: str = "learned",
                 mode: str = "sample", seed: int = 0, use_masks: bool = True):
        if mode not in EVAL_MODES:
            raise ValueError(f"evaluation mode must be one of {EVAL_MODES}, got {mode!r}")
        self.actors, self.layout, self.cfg, self.name = actors, layout, cfg, name
        self.mode, self.seed, self.use_masks = mode, seed, use_masks

    def agent_rng(self, world: int, agent: int) -> np.random.Generator:
        """The sampling stream of one agent in one world (the deployed agent k uses world 0)."""
        return np.random.default_rng([self.seed, world, agent])

    def reset(self, env: BatchEnv) -> None:
        self.env = env
        B, N = env.num_worlds, env.num_agents
        self.memory = [AgentMemory(B, env.height, env.width) for _ in range(N)]
        for k in range(N):
            self.memory[k].visit(env.pos[:, k])
        self.rngs = [[self.agent_rng(b, k) for k in range(N)] for b in range(B)]

    def act(self, obs: BatchObs) -> np.ndarray:
        B, N = obs.position.shape[:2]
        actions = np.zeros((B, N), dtype=np.int64)
        for k, actor in enumerate(self.actors):
            u = None if self.mode == "greedy" else np.array([self.rngs[b][k].random() for b in range(B)])
            actions[:, k] = act(actor, self.layout, obs.maps[:, k], obs.position[:, k], self.memory[k],
                                obs.action_mask[:, k], u, self.use_masks, N).actions
        return actions

    def observe(self, info: dict) -> None:
        for k, mem in enumerate(self.memory):
            mem.visit(self.env.pos[:, k])


def load_policy(model_dir: str | Path, env_cfg: EnvConfig | None = None, seed: int = 0,
                mode: str | None = None) -> LearnedPolicy:
    """A model folder as a policy. With `env_cfg` (the environment it is deployed or evaluated in) every field
    that shapes observations or rewards must match the checkpoint's, else CheckpointError names it. The policy's
    `cfg` is the checkpoint's env config; the mode defaults to the one the model was evaluated with."""
    actors, _critic, meta = load_model(model_dir, env_cfg)
    cfg = EnvConfig.from_dict(meta["env"])
    return LearnedPolicy(actors, ObsLayout(**meta["layout"]), cfg, name=str(model_dir),
                         mode=mode or meta.get("eval_mode", "sample"), seed=seed, use_masks=meta.get("masks", True))


def make_policy(name: str, seed: int = 0, tie_break: str = "random", env_cfg: EnvConfig | None = None):
    """A baseline by name or a model folder, and the env config to run it in (the model's, or the paper's)."""
    from dmarl_sim.baselines import BASELINES, Baseline

    if name in BASELINES:
        return Baseline(name, seed=seed, tie_break=tie_break), env_cfg or EnvConfig()
    if Path(name).is_dir():
        policy = load_policy(name, env_cfg, seed=seed)
        return policy, env_cfg or policy.cfg
    raise ValueError(f"--policy {name!r} is neither a baseline ({', '.join(BASELINES)}) nor a model folder")
