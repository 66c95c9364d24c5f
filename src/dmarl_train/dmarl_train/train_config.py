"""The trainer's configuration: one typed dataclass, the training world nested whole (`env`), a line of help
under every field. `dmarl train` generates one flag per field from it (dmarl_tools.config_args)."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from dmarl_agent.features import ObsLayout
from dmarl_core.config import EnvConfig

if TYPE_CHECKING:
    from dmarl_agent.frontier_layout import CandidateRules


@dataclass
class TrainConfig:
    env: EnvConfig = field(default_factory=EnvConfig)
    """the training world (reward case, horizon T, grid size, team, ranges, map family); every field is a flag"""
    total_steps: int = 1_000_000
    """environment steps (one step of one world) to train for"""
    seed: int = 0
    """seed of maps, starts, action sampling and initial weights"""
    out: str = "models/case4"
    """output model folder"""
    num_worlds: int = 16
    """B: worlds rolled out in parallel per iteration"""
    action_space: str = "primitive"
    """'primitive' (the paper's 10 actions, one actor per agent) or 'frontier' (learned frontier selection: one
    shared actor choosing a frontier target, stay or comm; any team and map size)"""
    team_sizes: str = ""
    """frontier only: comma-separated team sizes drawn per iteration (empty: env.num_agents)"""
    grid_sizes: str = ""
    """frontier only: comma-separated map sizes drawn per iteration (empty: env.grid_size)"""
    imitation_iterations: int = 0
    """frontier only: first iterations that imitate MinPos over the candidates (warm start) before HAPPO or ES"""
    frontier_learner: str = "happo"
    """frontier only, after the warm start: 'happo' (clipped sequential updates of the whole actor) or 'es'
    (evolution strategies on the actor's preference term: whole greedy episodes scored by the reward case)"""
    es_pairs: int = 6
    """es only: antithetic pairs of perturbations per iteration (each scored on the same num_worlds maps)"""
    es_sigma: float = 0.5
    """es only: standard deviation of the perturbations of the preference term"""
    es_lr: float = 0.1
    """es only: Adam step size on the preference term"""
    es_search: str = ""
    """es only: comma-separated coordinates of the preference term that ES perturbs and moves (names in
    dmarl_agent.frontier.PREFERENCE_NAMES, e.g. is_nearest,is_minpos,is_utility_pick,stay,comm); empty: all"""
    teacher_target: str = "minpos"
    """frontier only: the target the warm start teacher takes: 'minpos' (MinPos over the candidates) or 'utility'
    (the utility candidate, the minpos-gain rule over every frontier cell)"""
    teacher_comm_period: int = 10
    """frontier only: steps of the shared clock between the warm start teacher's comm decisions (a divisor of
    dmarl_agent.frontier_layout.COMM_PHASES = 10, so that the actor's clock-phase inputs can follow it); 0: when a
    teammate arrives in range (none was within one cell of it the step before: the actor's arrival input)"""
    hold_steps: int = 0
    """frontier only: a chosen target is kept until reached, no longer a frontier, or this many steps (a
    macro-action; comm stays a choice at every step; HAPPO's advantages then run over decisions); 0: a target is
    chosen anew every step"""
    ghost_steps: int = 0
    """frontier only: each agent simulates a teammate that left its range for this many steps and leaves the unknown
    cells it would see to it (`dmarl_agent.frontier.FrontierMemory`; the model keeps doing so when deployed); 0: off"""
    random_ties: bool = False
    """frontier only: the utility candidate is one of the cells tied for the best utility drawn at random (as the
    minpos-gain baseline breaks ties), not the lowest-index one; the model keeps doing so when deployed"""
    mate_windows: bool = False
    """frontier only: the unknown cells in the sensing window of a teammate an agent sees in range (its
    transmission map) count as known to the team, so they are not offered nor counted as gain; the model keeps
    doing so when deployed"""
    critic: str = "local"
    """frontier only: 'local' (each agent's candidates, the team's mean embedding, coverage and clock) or 'team'
    (also the team's union map with every agent's cell and held target: a centralized critic, training only)"""
    layout: str = "centred"
    """observation layout: 'centred' (crop + pooled view + memory) or 'plain' (the paper's 3 maps)"""
    masks: bool = True
    """mask actions that cannot succeed (moves into known obstacles/agents, comm with nobody in range)"""
    memory: bool = True
    """visit counts and last action as actor inputs (centred layout)"""
    hidden: int = 128
    """hidden width of actors and critic"""
    lr: float = 5e-4
    """actor learning rate"""
    critic_lr: float = 5e-4
    """critic learning rate"""
    epochs: int = 5
    """PPO epochs per iteration"""
    minibatches: int = 2
    """minibatches per epoch"""
    gamma: float = 0.99
    """discount"""
    gae_lambda: float = 0.95
    """GAE lambda"""
    clip: float = 0.2
    """PPO clip epsilon"""
    ent_coef: float = 0.01
    """entropy bonus"""
    max_grad_norm: float = 10.0
    """gradient clipping (global norm)"""
    eval_interval: int = 10
    """iterations between evaluations on the validation maps"""
    eval_maps: int = 8
    """validation maps (held out from training and from the 25 test maps)"""
    eval_horizon: int = 400
    """horizon of the validation runs"""
    eval_at_end: bool = True
    """evaluate the final model on the 25 test maps and write eval.json (dmarl train)"""
    checkpoint_interval: int = 5
    """iterations between checkpoints"""
    threads: int = field(default_factory=lambda: min(2, os.cpu_count() or 1))
    """torch threads of the updates (at most the machine's cores); a rollout shard always runs on one"""
    shard_worlds: int = 16
    """worlds per rollout shard (an ES iteration's members x maps, or an iteration's worlds, cut in shards of
    this many): the unit of work a worker computes and the trainer otherwise computes one after another. The
    weights depend on it, never on --workers"""
    workers: int = 0
    """Ray actors that compute the rollout shards and the ES scores (the learner stays here); 0: everything in
    this process, and Ray is never imported"""
    ray_address: str = ""
    """with --workers: the address of a running Ray cluster to join (e.g. 127.0.0.1:6379); empty: start a local
    one on loopback"""
    resume: bool = False
    """continue from the newest complete checkpoint in `out`"""
    overwrite: bool = False
    """replace a model or training run that `out` already holds (without it, such a folder is refused)"""
    log_tensorboard: bool = True
    """also write TensorBoard event files under out/logs"""
    command: str = ""
    """the command line that started the run (recorded in config.json; set by dmarl train)"""

    def validate(self) -> None:
        """Raises ValueError naming the first field out of range (the env config validates itself)."""
        for name in ("total_steps", "num_worlds", "epochs", "minibatches", "hidden", "eval_interval",
                     "checkpoint_interval", "threads", "eval_maps", "eval_horizon", "shard_worlds"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        cores = os.cpu_count() or 1
        if not 1 <= self.threads <= cores:
            raise ValueError(f"--threads must be in 1..{cores} (the cores of this machine), got {self.threads}")
        for name in ("lr", "critic_lr", "clip"):
            if not getattr(self, name) > 0:
                raise ValueError(f"--{name.replace('_', '-')} must be positive, got {getattr(self, name)}")
        if not (0 < self.gamma <= 1 and 0 <= self.gae_lambda <= 1):
            raise ValueError(f"gamma must be in (0, 1] and gae_lambda in [0, 1], got {self.gamma}, {self.gae_lambda}")
        if self.ent_coef < 0 or self.max_grad_norm <= 0:
            raise ValueError(f"--ent-coef must be >= 0 and --max-grad-norm > 0, got {self.ent_coef}, "
                             f"{self.max_grad_norm}")
        ObsLayout(kind=self.layout, memory=self.memory)  # raises naming a bad layout
        if self.action_space not in ("primitive", "frontier"):
            raise ValueError(f"--action-space must be 'primitive' or 'frontier', got {self.action_space!r}")
        if self.action_space == "primitive" and (self.team_sizes or self.grid_sizes or self.imitation_iterations):
            raise ValueError("--team-sizes, --grid-sizes and --imitation-iterations need --action-space frontier")
        if self.frontier_learner not in ("happo", "es"):
            raise ValueError(f"--frontier-learner must be 'happo' or 'es', got {self.frontier_learner!r}")
        if self.frontier_learner == "es" and self.action_space != "frontier":
            raise ValueError("--frontier-learner es needs --action-space frontier")
        if self.es_pairs < 1 or self.es_sigma <= 0 or self.es_lr <= 0:
            raise ValueError(f"--es-pairs must be >= 1 and --es-sigma, --es-lr > 0, got {self.es_pairs}, "
                             f"{self.es_sigma}, {self.es_lr}")
        self.es_coordinates()  # raises naming an unknown coordinate
        if self.critic not in ("local", "team"):
            raise ValueError(f"--critic must be 'local' or 'team', got {self.critic!r}")
        if self.critic == "team" and self.action_space != "frontier":
            raise ValueError("--critic team needs --action-space frontier")
        from dmarl_agent.frontier_layout import COMM_PHASES

        if self.teacher_target not in ("minpos", "utility"):
            raise ValueError(f"--teacher-target must be 'minpos' or 'utility', got {self.teacher_target!r}")
        if self.teacher_comm_period < 0 or (self.teacher_comm_period and COMM_PHASES % self.teacher_comm_period):
            raise ValueError(f"--teacher-comm-period must be 0 (on arrival) or divide {COMM_PHASES} (the actor's "
                             f"clock phases), got {self.teacher_comm_period}")
        if self.hold_steps < 0:
            raise ValueError(f"--hold-steps must be >= 0, got {self.hold_steps}")
        if self.hold_steps and self.action_space != "frontier":
            raise ValueError("--hold-steps needs --action-space frontier (a held target is a frontier choice)")
        if self.ghost_steps < 0:
            raise ValueError(f"--ghost-steps must be >= 0, got {self.ghost_steps}")
        if self.ghost_steps and self.action_space != "frontier":
            raise ValueError("--ghost-steps needs --action-space frontier (ghosts shape the frontier candidates)")
        for flag, on in (("--random-ties", self.random_ties), ("--mate-windows", self.mate_windows)):
            if on and self.action_space != "frontier":
                raise ValueError(f"{flag} needs --action-space frontier (it is a rule of the frontier candidates)")
        if self.workers < 0:
            raise ValueError(f"--workers must be >= 0, got {self.workers}")
        if self.ray_address and not self.workers:
            raise ValueError("--ray-address needs --workers N (the actors to start on that cluster)")
        if self.imitation_iterations < 0:
            raise ValueError(f"--imitation-iterations must be >= 0, got {self.imitation_iterations}")
        for name, low in (("team_sizes", 1), ("grid_sizes", 8)):
            for value in self.sizes(name):
                if value < low:
                    raise ValueError(f"--{name.replace('_', '-')}: every entry must be >= {low}, got {value}")

    def es_coordinates(self) -> list[int]:
        """Indices into the actor's preference term that the ES stage searches (`es_search`; empty: all)."""
        from dmarl_agent.frontier import PREFERENCE_NAMES

        names = [n.strip() for n in self.es_search.split(",") if n.strip()]
        unknown = [n for n in names if n not in PREFERENCE_NAMES]
        if unknown:
            raise ValueError(f"--es-search: unknown coordinate(s) {', '.join(unknown)}; "
                             f"choose from {', '.join(PREFERENCE_NAMES)}")
        return [PREFERENCE_NAMES.index(n) for n in names] if names else list(range(len(PREFERENCE_NAMES)))

    def sizes(self, name: str) -> list[int]:
        """The team or grid sizes of a frontier run (`team_sizes` / `grid_sizes`; default: the env's one)."""
        text = getattr(self, name)
        if not text:
            return [self.env.num_agents if name == "team_sizes" else self.env.grid_size]
        try:
            return [int(v) for v in text.split(",")]
        except ValueError:
            raise ValueError(f"--{name.replace('_', '-')} must be comma-separated integers, got {text!r}") from None

    def candidate_rules(self) -> CandidateRules:
        """The rules of the frontier candidates this run trains with (`frontier_layout.CandidateRules`)."""
        from dmarl_agent.frontier_layout import CandidateRules

        return CandidateRules(self.ghost_steps, self.random_ties, self.mate_windows)
