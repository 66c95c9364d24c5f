"""Actor inference, in one place: the trainer's rollout, evaluation (vectorized over worlds) and the agent
node (one world, one agent) all call `act`, and every model folder is opened by `load_policy`.

Each agent keeps its own memory (visit counts, last action) and its own random stream, seeded from
(seed, world, agent), so a sampled run is reproducible in and out of process."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch

from dmarl_core import seeds
from dmarl_core.actions import COMM
from dmarl_core.cells import UNKNOWN
from dmarl_core.config import EnvConfig
from dmarl_core.observation import BatchObs

from .checkpoint import load_model
from .features import ObsLayout, actor_features
from .frontier import (
    COMM_CHOICE,
    HOLD_CHOICE,
    MAX_CANDIDATES,
    Candidates,
    FrontierActor,
    FrontierMemory,
    candidates,
    choice_mask,
    choices_to_actions,
    held_targets,
)
from .frontier_layout import DEFAULT_RULES, STAY_CHOICE, CandidateRules
from .networks import Actor

EVAL_MODES = ("sample", "greedy")


class Worlds(Protocol):
    """What a policy reads of the batch of worlds it is reset in (the simulator's BatchEnv has it)."""

    cfg: EnvConfig
    num_worlds: int
    num_agents: int
    height: int
    width: int
    pos: np.ndarray  # (B, N, 2) [y, x]


@runtime_checkable
class DeployedPolicy(Protocol):
    """A policy as evaluation runs it (`reset`, `act`, `observe` over a batch of worlds: `evaluation.Policy`) and as one
    deployed agent runs it (`AgentBrain`): agent k of world b draws from `agent_rng(b, k)`, keeps the memory
    `agent_memory` gives, is told where it stands (`moved`) and chooses one action (`decide_one`) from the same
    features as in evaluation, so a deployed run equals `dmarl eval` step for step. `LearnedPolicy` (an actor per
    agent, primitive actions) and `FrontierPolicy` (one shared actor over frontier targets) implement it."""

    name: str
    cfg: EnvConfig  # the world the policy acts in
    mode: str  # one of EVAL_MODES

    @property
    def team_size(self) -> int: ...

    def agent_rng(self, world: int, agent: int) -> np.random.Generator: ...

    def reset(self, env: Worlds) -> None: ...

    def act(self, obs: BatchObs) -> np.ndarray: ...

    def observe(self, info: dict) -> None: ...

    def agent_memory(self, height: int, width: int) -> Any: ...

    def moved(self, memory: Any, position: np.ndarray) -> None: ...

    def decide_one(self, k: int, memory: Any, local: np.ndarray, global_map: np.ndarray, trans: np.ndarray,
                   position: np.ndarray, mask: np.ndarray, rng: np.random.Generator) -> int: ...


class _PolicyBase:
    """What both policy kinds share: name, world, mode (checked) and the per-agent random streams."""

    def __init__(self, cfg: EnvConfig, name: str, mode: str, seed: int):
        if mode not in EVAL_MODES:
            raise ValueError(f"evaluation mode must be one of {EVAL_MODES}, got {mode!r}")
        self.cfg, self.name, self.mode, self.seed = cfg, name, mode, seed
        self.meta: dict = {}  # the checkpoint's config.json when loaded from a model folder
        self.first_world = 0  # world b of a batch is world first_world + b of the whole evaluation (a worker's part)

    def agent_rng(self, world: int, agent: int) -> np.random.Generator:
        """The sampling stream of one agent in one world of a batch (the deployed agent k uses world 0)."""
        return seeds.agent_rng(self.seed, self.first_world + world, agent)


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


class LearnedPolicy(_PolicyBase):
    """A DeployedPolicy with one actor per agent over the paper's primitive actions."""

    def __init__(self, actors: list[Actor], layout: ObsLayout, cfg: EnvConfig, name: str = "learned",
                 mode: str = "sample", seed: int = 0, use_masks: bool = True):
        super().__init__(cfg, name, mode, seed)
        self.actors, self.layout, self.use_masks = actors, layout, use_masks

    def reset(self, env: Worlds) -> None:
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

    # one deployed agent (the agent node): the same inference on world 0
    @property
    def team_size(self) -> int:
        return len(self.actors)

    def agent_memory(self, height: int, width: int) -> AgentMemory:
        return AgentMemory(1, height, width)

    def moved(self, memory: AgentMemory, position: np.ndarray) -> None:
        memory.visit(position[None])

    def decide_one(self, k: int, memory: AgentMemory, local: np.ndarray, global_map: np.ndarray, trans: np.ndarray,
                   position: np.ndarray, mask: np.ndarray, rng: np.random.Generator) -> int:
        maps = np.stack([local, global_map, trans])[None]
        u = None if self.mode == "greedy" else np.array([rng.random()])
        return int(act(self.actors[k], self.layout, maps, position[None], memory, mask[None], u, self.use_masks,
                       self.cfg.num_agents).actions[0])


@dataclass(frozen=True)
class FrontierView:
    """What M agent rows see for one decision: their global and transmission maps (M, H, W), cells [y, x]
    (M, 2) and action masks (M, 10)."""

    global_map: np.ndarray
    trans: np.ndarray
    position: np.ndarray
    action_mask: np.ndarray

    @classmethod
    def of_batch(cls, obs: BatchObs) -> FrontierView:
        """Every agent of every world of a BatchObs, agent rows world-major (row b * N + k)."""
        M = obs.position.shape[0] * obs.position.shape[1]
        maps = obs.maps.reshape(M, 3, *obs.maps.shape[-2:])
        return cls(maps[:, 1], maps[:, 2], obs.position.reshape(M, 2), obs.action_mask.reshape(M, -1))


@dataclass(frozen=True)
class Draws:
    """The uniforms of one decision, per row: `choice` samples the actor's choice (None: argmax); `move` the
    planner's random move after a failed one and, where the rules say so, the utility candidate's tie-break."""

    choice: np.ndarray | None
    move: np.ndarray


@dataclass
class FrontierOptions:
    """What M agents may choose this step: the candidates, the choice mask, the actor's log-probabilities."""

    candidates: Candidates
    mask: torch.Tensor  # (M, NUM_CHOICES) bool
    log_probs: torch.Tensor  # (M, NUM_CHOICES)
    comm_allowed: np.ndarray  # (M,) bool


@dataclass
class FrontierDecision:
    actions: np.ndarray  # (M,) primitive actions sent to the world
    choices: np.ndarray  # (M,) chosen slot: a candidate index, STAY_CHOICE, COMM_CHOICE or HOLD_CHOICE
    candidates: Candidates
    mask: torch.Tensor  # (M, NUM_CHOICES) bool
    log_prob: torch.Tensor  # (M,) log pi(choice | o)


@torch.no_grad()
def frontier_options(actor: FrontierActor, memory: FrontierMemory, view: FrontierView, draws: Draws,
                     comm_cells: float, allow_comm: bool = True,
                     preference: torch.Tensor | None = None) -> FrontierOptions:
    """The candidates of each row's own map (by the memory's rules) and the actor's distribution over them.
    `allow_comm=False` masks comm out (an ablation); `preference`: (M, F+2) per-row preference terms in place of
    the actor's own (`FrontierActor`)."""
    comm_allowed = np.asarray(view.action_mask[:, COMM]).astype(bool) & allow_comm
    cand = candidates(view.global_map, view.trans, view.position, memory, comm_allowed, comm_cells, draws.move)
    mask = choice_mask(cand, comm_allowed)
    logits = actor(cand.features, cand.context, mask, preference)
    return FrontierOptions(cand, mask, torch.log_softmax(logits, -1), comm_allowed)


@torch.no_grad()
def act_frontier(actor: FrontierActor, memory: FrontierMemory, view: FrontierView, draws: Draws,
                 comm_cells: float, allow_comm: bool = True,
                 preference: torch.Tensor | None = None) -> FrontierDecision:
    """M agents choose a frontier target, stay or comm by the actor (sampled with `draws.choice`, argmax when
    None), and the planner turns it into a primitive action. With `memory.rules.hold_steps` > 0 a chosen target
    is kept (HOLD_CHOICE) until it is reached, is no longer a frontier cell, or hold_steps steps have passed; comm
    stays the actor's choice at every step (a held target survives a comm). Records the choice in `memory`."""
    options = frontier_options(actor, memory, view, draws, comm_cells, allow_comm, preference)
    choices = choose(options.log_probs.exp().double().numpy(), draws.choice).astype(np.int64)
    if memory.rules.hold_steps > 0:
        choices = hold_or_choose(options.candidates, memory, view.position, choices, memory.rules.hold_steps)
    return carry_out(options, choices, memory, view, draws)


def carry_out(options: FrontierOptions, choices: np.ndarray, memory: FrontierMemory, view: FrontierView,
              draws: Draws) -> FrontierDecision:
    """The planner's primitive action for each row's choice, recorded in `memory`, with the choice's
    log-probability under the actor (a held target: no draw, 0)."""
    cand = options.candidates
    actions = choices_to_actions(cand, choices, view.position, view.action_mask, memory.collided(view.position),
                                 draws.move, memory.target)
    memory.remember(actions, view.position, (view.global_map == UNKNOWN).reshape(len(view.position), -1).sum(1))
    held = torch.from_numpy(choices == HOLD_CHOICE)
    taken = torch.from_numpy(np.where(choices == HOLD_CHOICE, STAY_CHOICE, choices))
    log_prob = torch.where(held, 0.0, options.log_probs.gather(1, taken[:, None]).squeeze(1))
    return FrontierDecision(actions, choices, cand, options.mask, log_prob)


def hold_or_choose(cand: Candidates, memory: FrontierMemory, position: np.ndarray, choices: np.ndarray,
                   hold_steps: int) -> np.ndarray:
    """The macro-action rule: where the agent holds a target and did not choose comm, it keeps the target
    (HOLD_CHOICE); a target chosen now is held from here on; stay or comm at a decision point drops the target."""
    held = held_targets(cand, memory, position, hold_steps)
    keep = held & (choices != COMM_CHOICE)
    picked = ~held & (choices < MAX_CANDIDATES)
    rows = np.flatnonzero(picked)
    memory.target[rows] = cand.cells.numpy()[rows, choices[rows]]
    memory.target_age[rows] = 1
    memory.target_age[held] += 1  # the steps a held target has lasted, a comm step included
    memory.target[~held & ~picked] = -1
    return np.where(keep, HOLD_CHOICE, choices)


class FrontierPolicy(_PolicyBase):
    """A DeployedPolicy with one shared actor over frontier targets, for every agent of any team and map size.
    Agent k of world b draws two uniforms a step from its own stream (choice, planner)."""

    def __init__(self, actor: FrontierActor, cfg: EnvConfig, name: str = "frontier", mode: str = "sample",
                 seed: int = 0, allow_comm: bool = True, rules: CandidateRules = DEFAULT_RULES):
        super().__init__(cfg, name, mode, seed)
        self.actor = actor
        self.rules = rules  # how the candidates are built and how long a target is held: `FrontierMemory`
        self.allow_comm = allow_comm  # False: comm is never chosen (the ablation of docs/results_discussion.md)

    def reset(self, env: Worlds) -> None:
        self.env = env
        B, N = env.num_worlds, env.num_agents
        self.memory = FrontierMemory(B * N, env.height, env.width, self.rules)
        self.memory.assign_headings(np.tile(np.arange(N), B), N)  # row b * N + k is agent k of world b
        self.rngs = [self.agent_rng(b, k) for b in range(B) for k in range(N)]

    def draws(self) -> Draws:
        """This step's uniforms of every agent row: two from each agent's own stream (choice, planner)."""
        u = np.array([r.random(2) for r in self.rngs])
        return Draws(None if self.mode == "greedy" else u[:, 0], u[:, 1])

    def decide(self, view: FrontierView, draws: Draws) -> FrontierDecision:
        return act_frontier(self.actor, self.memory, view, draws, self.env.cfg.comm_cells, self.allow_comm)

    def act(self, obs: BatchObs) -> np.ndarray:
        B, N = obs.position.shape[:2]
        return self.decide(FrontierView.of_batch(obs), self.draws()).actions.reshape(B, N)

    def observe(self, info: dict) -> None:
        pass

    # one deployed agent (the agent node): the same inference on world 0
    @property
    def team_size(self) -> int:
        return self.cfg.num_agents

    def agent_memory(self, height: int, width: int) -> FrontierMemory:
        return FrontierMemory(1, height, width, self.rules)

    def moved(self, memory: FrontierMemory, position: np.ndarray) -> None:
        pass  # the frontier memory is updated when the agent decides

    def decide_one(self, k: int, memory: FrontierMemory, local: np.ndarray, global_map: np.ndarray,
                   trans: np.ndarray, position: np.ndarray, mask: np.ndarray, rng: np.random.Generator) -> int:
        u = rng.random(2)  # two uniforms a step, as `act` draws them
        if np.isnan(memory.heading).any():  # a memory of `agent_memory`: this agent's own heading
            memory.assign_headings(np.array([k]), self.team_size)
        view = FrontierView(global_map[None], trans[None], position[None], mask[None])
        draws = Draws(None if self.mode == "greedy" else u[:1], u[1:])
        return int(act_frontier(self.actor, memory, view, draws, self.cfg.comm_cells, self.allow_comm).actions[0])


def load_policy(model_dir: str | Path, env_cfg: EnvConfig | None = None, seed: int = 0,
                mode: str | None = None) -> LearnedPolicy | FrontierPolicy:
    """A model folder as a policy. With `env_cfg` (the environment it is deployed or evaluated in) every field
    that shapes observations or rewards must match the checkpoint's, else CheckpointError names it. The policy's
    `cfg` is the checkpoint's env config; the mode defaults to the one the model was evaluated with. A frontier
    model (one shared actor) runs in any team and map size: its `cfg` is `env_cfg` when given."""
    actors, _critic, meta = load_model(model_dir, env_cfg)
    policy: LearnedPolicy | FrontierPolicy
    if meta.get("action_space") == "frontier":
        cfg = env_cfg or EnvConfig.from_dict(meta["env"])
        assert isinstance(actors[0], FrontierActor)  # load_model built it from the frontier layout
        policy = FrontierPolicy(actors[0], cfg, name=str(model_dir), mode=mode or meta.get("eval_mode", "greedy"),
                                seed=seed, rules=CandidateRules.from_meta(meta))
    else:
        primitive = [a for a in actors if isinstance(a, Actor)]  # load_model built one per agent
        policy = LearnedPolicy(primitive, ObsLayout(**meta["layout"]), EnvConfig.from_dict(meta["env"]),
                               name=str(model_dir), mode=mode or meta.get("eval_mode", "sample"), seed=seed,
                               use_masks=meta.get("masks", True))
    policy.meta = meta  # the checkpoint's config.json, for callers that report or check it
    return policy
