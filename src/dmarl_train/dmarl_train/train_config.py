"""The trainer's configuration: one typed dataclass of sections (the training world `env`, the run's bookkeeping
`run`, what is learned `policy`, the frontier action space's own `frontier`, the `happo` and `es` learners), a line
of help under every field. `dmarl train` generates one flag per field from it (dmarl_tools.config_args; a section's
`FLAG_PREFIX` goes before its fields' names, e.g. `--es-pairs`), and a recipe file (recipes/<model>.toml) holds
the same sections (`recipe.load_recipe`)."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, fields, replace
from typing import TYPE_CHECKING, Any, ClassVar, Literal, get_args

from dmarl_agent.features import ObsLayout
from dmarl_core.config import EnvConfig

if TYPE_CHECKING:
    from dmarl_agent.frontier_layout import CandidateRules

ActionSpace = Literal["primitive", "frontier"]
FrontierLearner = Literal["happo", "es", "dagger"]
TeacherTarget = Literal["minpos", "utility", "oracle", "oracle-corrected"]
CriticKind = Literal["local", "team"]
LayoutKind = Literal["centred", "plain"]


@dataclass
class RunConfig:
    """How long, where, with which seed, and the run's bookkeeping (none of it shapes what is learned but
    total_steps, seed, num_worlds and shard_worlds)."""

    total_steps: int = 1_000_000
    """environment steps (one step of one world) to train for"""
    seed: int = 0
    """seed of maps, starts, action sampling and initial weights"""
    out: str = "models/case4"
    """output model folder"""
    num_worlds: int = 16
    """B: worlds rolled out in parallel per iteration"""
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


@dataclass
class PolicyConfig:
    """What is learned: the action space, the observation layout and the networks."""

    action_space: ActionSpace = "primitive"
    """'primitive' (the paper's 10 actions, one actor per agent) or 'frontier' (learned frontier selection: one
    shared actor choosing a frontier target, stay or comm; any team and map size)"""
    layout: LayoutKind = "centred"
    """observation layout (primitive): 'centred' (crop + pooled view + memory) or 'plain' (the paper's 3 maps)"""
    masks: bool = True
    """mask actions that cannot succeed (moves into known obstacles/agents, comm with nobody in range)"""
    memory: bool = True
    """visit counts and last action as actor inputs (centred layout)"""
    hidden: int = 128
    """hidden width of actors and critic"""
    critic: CriticKind = "local"
    """frontier only: 'local' (each agent's candidates, the team's mean embedding, coverage and clock) or 'team'
    (also the team's union map with every agent's cell and held target: a centralized critic, training only)"""


@dataclass
class FrontierConfig:
    """The frontier action space: the mixed teams and maps it trains on, its warm start, its learner after it, and
    the rules of its candidates (which the model keeps when deployed)."""

    team_sizes: tuple[int, ...] = ()
    """comma-separated team sizes drawn per iteration (empty: env.num_agents)"""
    grid_sizes: tuple[int, ...] = ()
    """comma-separated map sizes drawn per iteration (empty: env.grid_size)"""
    imitation_iterations: int = 0
    """first iterations that imitate the teacher over the candidates (warm start) before HAPPO or ES"""
    frontier_learner: FrontierLearner = "happo"
    """after the warm start: 'happo' (clipped sequential updates of the whole actor), 'es' (evolution strategies on
    the actor's preference term: whole greedy episodes scored by the reward case) or 'dagger' (the team-union
    oracle's choice among the actor's own candidates, learned by cross-entropy on the actor's own states)"""
    teacher_target: TeacherTarget = "minpos"
    """the target the warm start's teacher takes: 'minpos' (MinPos over the candidates), 'utility' (the utility
    candidate, the minpos-gain rule over every frontier cell), 'oracle' (the team-union oracle's pick among the
    candidates) or 'oracle-corrected' (the utility candidate unless a teammate has mapped it, then the oracle's
    pick): both oracles for training only, they read the whole team's map"""
    dagger_labels: TeacherTarget = "oracle"
    """DAgger: the teacher whose choices label the actor's states: 'oracle' (the team-union oracle's pick among
    the actor's candidates) or 'oracle-corrected' (the utility candidate unless a teammate has mapped it, then the
    oracle's pick)"""
    dagger_beta: float = 0.5
    """DAgger: the share of agent rows that carry out the oracle's label in the first DAgger iteration (the rest
    the actor's greedy choice); it falls linearly to 0 over dagger_decay iterations"""
    dagger_decay: int = 10
    """DAgger: iterations over which the oracle's share of the acting falls from dagger_beta to 0"""
    dagger_buffer: int = 8
    """DAgger: the latest iterations whose labelled samples the actor is fitted on (the aggregated data set)"""
    dagger_epochs: int = 4
    """DAgger: passes over the aggregated samples per iteration (minibatches of 1024)"""
    teacher_comm_period: int = 10
    """steps of the shared clock between the warm start teacher's comm decisions (a divisor of
    dmarl_agent.frontier_layout.COMM_PHASES = 10, so that the actor's clock-phase inputs can follow it); 0: when a
    teammate arrives in range (none was within one cell of it the step before: the actor's arrival input)"""
    hold_steps: int = 0
    """a chosen target is kept until reached, no longer a frontier, or this many steps (a macro-action; comm stays
    a choice at every step; HAPPO's advantages then run over decisions); 0: a target is chosen anew every step"""
    ghost_steps: int = 0
    """each agent simulates a teammate that left its range for this many steps and leaves the unknown cells it
    would see to it (`dmarl_agent.frontier.FrontierMemory`); 0: off"""
    random_ties: bool = False
    """the utility candidate is one of the cells tied for the best utility drawn at random (as the minpos-gain
    baseline breaks ties), not the lowest-index one"""
    mate_windows: bool = False
    """the unknown cells in the sensing window of a teammate an agent sees in range (its transmission map) count
    as known to the team, so they are not offered nor counted as gain"""
    heading_cost: float = 0.0
    """the heading convention: agent k of a team of n leans towards the angle 2 pi k / n, its utility candidate
    costing up to this many steps of path more the further the cell's bearing turns from it (strongest-rule-heading
    uses 4); 0: off"""
    shared_draws: bool = False
    """HAPPO's rollouts: the agents of a world sample their choices from one uniform a step (each agent's choice
    still follows its own pi), so teammates that would both choose comm do so in the same step instead of wasting
    the comm one of them drew alone; evaluation and deployment are greedy and unaffected"""


@dataclass
class HappoConfig:
    """The HAPPO learner (the paper's Eqs. 2-4) and the optimisers every learner shares."""

    lr: float = 5e-4
    """actor learning rate (also the warm start's)"""
    critic_lr: float = 5e-4
    """critic learning rate"""
    epochs: int = 5
    """PPO epochs per iteration"""
    minibatches: int = 2
    """minibatches per epoch"""
    gamma: float = 0.99
    """discount (also of the ES score)"""
    gae_lambda: float = 0.95
    """GAE lambda"""
    clip: float = 0.2
    """PPO clip epsilon"""
    ent_coef: float = 0.01
    """entropy bonus"""
    max_grad_norm: float = 10.0
    """gradient clipping (global norm)"""
    kl_coef: float = 0.0
    """> 0 (frontier HAPPO): the actor's loss adds this x KL(pi || the warm start's pi), an anchor against collapse"""


@dataclass
class EsConfig:
    """Evolution strategies on the frontier actor's preference term (`frontier.frontier_learner = "es"`)."""

    FLAG_PREFIX: ClassVar[str] = "es_"

    pairs: int = 6
    """antithetic pairs of perturbations per iteration (each scored on the same num_worlds maps)"""
    sigma: float = 0.5
    """standard deviation of the perturbations of the preference term"""
    lr: float = 0.1
    """Adam step size on the preference term"""
    search: tuple[str, ...] = ()
    """comma-separated coordinates of the preference term that ES perturbs and moves (names in
    dmarl_agent.frontier.PREFERENCE_NAMES, e.g. is_nearest,is_minpos,is_utility_pick,stay,comm); empty: all"""


@dataclass
class TrainConfig:
    env: EnvConfig = field(default_factory=EnvConfig)
    """the training world (reward case, horizon T, grid size, team, ranges, map family); every field is a flag"""
    run: RunConfig = field(default_factory=RunConfig)
    """length, seed, output folder and bookkeeping of the run"""
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    """what is learned"""
    frontier: FrontierConfig = field(default_factory=FrontierConfig)
    """the frontier action space's training"""
    happo: HappoConfig = field(default_factory=HappoConfig)
    """the HAPPO learner and the optimisers"""
    es: EsConfig = field(default_factory=EsConfig)
    """the ES learner"""

    def updated(self, **changes) -> TrainConfig:
        """This config with some fields changed, each named as its flag is without the dashes (`seed`, `es_pairs`,
        `reward_case`), or a whole section by its name (`env=...`): `recipe.updated(seed=1, out="models/x")`."""
        whole = {name: changes.pop(name) for name in [f.name for f in fields(self)] if name in changes}
        sections: dict[str, dict] = {}
        for section in fields(self):
            part = getattr(self, section.name)
            prefix = getattr(type(part), "FLAG_PREFIX", "")
            for f in fields(part):
                if prefix + f.name in changes:
                    sections.setdefault(section.name, {})[f.name] = changes.pop(prefix + f.name)
        if changes:
            raise ValueError(f"no such training setting: {', '.join(sorted(changes))}")
        return replace(self, **whole, **{name: replace(whole.get(name, getattr(self, name)), **values)
                                         for name, values in sections.items()})

    def validate(self) -> None:
        """Raises ValueError naming the first field out of range (the env config validates itself)."""
        run, policy, frontier, happo, es = self.run, self.policy, self.frontier, self.happo, self.es
        section: Any  # the section a field of the checks below belongs to
        for section, name in ((frontier, "team_sizes"), (frontier, "grid_sizes"), (es, "search")):
            if not isinstance(getattr(section, name), tuple):
                raise ValueError(f"{name} must be a tuple (comma-separated on the command line), got "
                                 f"{getattr(section, name)!r}")
        for section, name in ((run, "total_steps"), (run, "num_worlds"), (happo, "epochs"), (happo, "minibatches"),
                              (policy, "hidden"), (run, "eval_interval"), (run, "checkpoint_interval"),
                              (run, "threads"), (run, "eval_maps"), (run, "eval_horizon"), (run, "shard_worlds")):
            if getattr(section, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(section, name)}")
        cores = os.cpu_count() or 1
        if not 1 <= run.threads <= cores:
            raise ValueError(f"--threads must be in 1..{cores} (the cores of this machine), got {run.threads}")
        for name in ("lr", "critic_lr", "clip"):
            if not getattr(happo, name) > 0:
                raise ValueError(f"--{name.replace('_', '-')} must be positive, got {getattr(happo, name)}")
        if not (0 < happo.gamma <= 1 and 0 <= happo.gae_lambda <= 1):
            raise ValueError(f"gamma must be in (0, 1] and gae_lambda in [0, 1], got {happo.gamma}, "
                             f"{happo.gae_lambda}")
        if happo.ent_coef < 0 or happo.max_grad_norm <= 0:
            raise ValueError(f"--ent-coef must be >= 0 and --max-grad-norm > 0, got {happo.ent_coef}, "
                             f"{happo.max_grad_norm}")
        if frontier.shared_draws and (policy.action_space != "frontier" or frontier.frontier_learner != "happo"):
            raise ValueError("--shared-draws shapes HAPPO's sampled rollouts: it needs --action-space frontier and "
                             "--frontier-learner happo")
        if happo.kl_coef < 0:
            raise ValueError(f"--kl-coef must be >= 0, got {happo.kl_coef}")
        if happo.kl_coef and (policy.action_space != "frontier" or frontier.frontier_learner != "happo"
                              or not frontier.imitation_iterations):
            raise ValueError("--kl-coef anchors HAPPO to a warm start: it needs --action-space frontier, "
                             "--frontier-learner happo and --imitation-iterations >= 1")
        for section, name, kind in ((policy, "action_space", ActionSpace), (policy, "layout", LayoutKind),
                                    (policy, "critic", CriticKind), (frontier, "frontier_learner", FrontierLearner),
                                    (frontier, "teacher_target", TeacherTarget)):
            if getattr(section, name) not in get_args(kind):
                raise ValueError(f"--{name.replace('_', '-')} must be one of {', '.join(get_args(kind))}, got "
                                 f"{getattr(section, name)!r}")
        ObsLayout(kind=policy.layout, memory=policy.memory)  # raises naming a bad layout
        primitive = policy.action_space == "primitive"
        if primitive and (frontier.team_sizes or frontier.grid_sizes or frontier.imitation_iterations):
            raise ValueError("--team-sizes, --grid-sizes and --imitation-iterations need --action-space frontier")
        if frontier.frontier_learner == "es" and primitive:
            raise ValueError("--frontier-learner es needs --action-space frontier")
        if es.pairs < 1 or es.sigma <= 0 or es.lr <= 0:
            raise ValueError(f"--es-pairs must be >= 1 and --es-sigma, --es-lr > 0, got {es.pairs}, {es.sigma}, "
                             f"{es.lr}")
        self.es_coordinates()  # raises naming an unknown coordinate
        if policy.critic == "team" and primitive:
            raise ValueError("--critic team needs --action-space frontier")
        from dmarl_agent.frontier_layout import COMM_PHASES

        period = frontier.teacher_comm_period
        if period < 0 or (period and COMM_PHASES % period):
            raise ValueError(f"--teacher-comm-period must be 0 (on arrival) or divide {COMM_PHASES} (the actor's "
                             f"clock phases), got {period}")
        if frontier.frontier_learner == "dagger":
            if primitive:
                raise ValueError("--frontier-learner dagger needs --action-space frontier")
            if frontier.hold_steps:
                raise ValueError("--frontier-learner dagger labels every step: --hold-steps must be 0")
        if frontier.dagger_labels not in ("oracle", "oracle-corrected"):
            raise ValueError(f"--dagger-labels must be oracle or oracle-corrected, got {frontier.dagger_labels!r}")
        if not 0 <= frontier.dagger_beta <= 1:
            raise ValueError(f"--dagger-beta must be in [0, 1], got {frontier.dagger_beta}")
        for name in ("dagger_decay", "dagger_buffer", "dagger_epochs"):
            if getattr(frontier, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(frontier, name)}")
        if frontier.hold_steps < 0:
            raise ValueError(f"--hold-steps must be >= 0, got {frontier.hold_steps}")
        if frontier.hold_steps and primitive:
            raise ValueError("--hold-steps needs --action-space frontier (a held target is a frontier choice)")
        if frontier.ghost_steps < 0:
            raise ValueError(f"--ghost-steps must be >= 0, got {frontier.ghost_steps}")
        if frontier.ghost_steps and primitive:
            raise ValueError("--ghost-steps needs --action-space frontier (ghosts shape the frontier candidates)")
        if not (math.isfinite(frontier.heading_cost) and frontier.heading_cost >= 0):
            raise ValueError(f"--heading-cost must be a finite number >= 0, got {frontier.heading_cost}")
        for flag, on in (("--random-ties", frontier.random_ties), ("--mate-windows", frontier.mate_windows),
                         ("--heading-cost", frontier.heading_cost > 0)):
            if on and primitive:
                raise ValueError(f"{flag} needs --action-space frontier (it is a rule of the frontier candidates)")
        if run.workers < 0:
            raise ValueError(f"--workers must be >= 0, got {run.workers}")
        if run.ray_address and not run.workers:
            raise ValueError("--ray-address needs --workers N (the actors to start on that cluster)")
        if frontier.imitation_iterations < 0:
            raise ValueError(f"--imitation-iterations must be >= 0, got {frontier.imitation_iterations}")
        for name, low in (("team_sizes", 1), ("grid_sizes", 8)):
            for value in self.sizes(name):
                if value < low:
                    raise ValueError(f"--{name.replace('_', '-')}: every entry must be >= {low}, got {value}")

    def es_coordinates(self) -> list[int]:
        """Indices into the actor's preference term that the ES stage searches (`es.search`; empty: all)."""
        from dmarl_agent.frontier import PREFERENCE_NAMES

        unknown = [n for n in self.es.search if n not in PREFERENCE_NAMES]
        if unknown:
            raise ValueError(f"--es-search: unknown coordinate(s) {', '.join(unknown)}; "
                             f"choose from {', '.join(PREFERENCE_NAMES)}")
        if self.es.search:
            return [PREFERENCE_NAMES.index(n) for n in self.es.search]
        return list(range(len(PREFERENCE_NAMES)))

    def sizes(self, name: str) -> list[int]:
        """The team or grid sizes of a frontier run (`frontier.team_sizes` / `grid_sizes`; default: the env's)."""
        values = getattr(self.frontier, name)
        if not values:
            return [self.env.num_agents if name == "team_sizes" else self.env.grid_size]
        return list(values)

    def candidate_rules(self) -> CandidateRules:
        """The rules of the frontier candidates this run trains with (`frontier_layout.CandidateRules`)."""
        from dmarl_agent.frontier_layout import CandidateRules

        f = self.frontier
        return CandidateRules(f.ghost_steps, f.random_ties, f.mate_windows, f.hold_steps, f.heading_cost)
