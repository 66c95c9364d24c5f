"""The imitation warm start's teacher: a rule over the frontier candidates that the actor learns to copy first
(MinPos's pick, or the utility candidate, the minpos-gain rule over every frontier cell), and the comm rule of the
heuristics (every `comm_period` steps of the shared clock when a teammate is in range, or when one arrives in
range). It is the trainer's, never the deployed agent's; `TeacherPolicy` runs it on its own for evaluation."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from dmarl_agent.frontier import Candidates, FrontierActor, FrontierMemory
from dmarl_agent.frontier_layout import COMM_CHOICE, COMM_PHASES, STAY_CHOICE, UTILITY_SLOT, CandidateRules
from dmarl_agent.policy import (
    Draws,
    FrontierDecision,
    FrontierPolicy,
    FrontierView,
    Worlds,
    carry_out,
    frontier_options,
    hold_or_choose,
)
from dmarl_core.config import EnvConfig

from .oracle import oracle_choices
from .train_config import TeacherTarget

ORACLE_TARGETS = ("oracle", "oracle-corrected")  # teachers that read the whole team's map (training only)
Union = tuple[np.ndarray, np.ndarray]  # BatchEnv.state() (B, 2, H, W) and the agents' cells (B, N, 2)


def union_of(env: Worlds) -> Union:
    """The worlds' union state and agents' cells, for an oracle teacher; a clear error where `env` has none."""
    state = getattr(env, "state", None)
    if not callable(state):
        raise TypeError("an oracle teacher needs worlds with the team's state (BatchEnv.state()), "
                        f"got {type(env).__name__}")
    return state(), env.pos


@dataclass(frozen=True)
class Teacher:
    target: TeacherTarget = "minpos"
    """'minpos' (MinPos's pick among the candidates), 'utility' (the utility candidate), 'oracle' (the team-union
    oracle's pick among the candidates, `oracle.oracle_choices`) or 'oracle-corrected' (the utility candidate
    unless a teammate has mapped it, then the oracle's pick); both oracles need the worlds' union state"""
    comm_period: int = COMM_PHASES
    """steps of the shared clock between comm decisions (a divisor of COMM_PHASES); 0: when a teammate arrives"""

    def choices(self, cand: Candidates, memory: FrontierMemory, comm_allowed: np.ndarray,
                union: Union | None = None) -> np.ndarray:
        """(M,) the teacher's choice per row: its target (stay where there is none), comm when due. `union`: the
        worlds' state and agents' cells (BatchEnv.state(), pos), which only the oracle targets read."""
        if self.target in ORACLE_TARGETS:
            if union is None:
                raise ValueError("the oracle teacher needs the worlds' union state")
            rule = np.where(cand.valid[:, UTILITY_SLOT].numpy(), UTILITY_SLOT, STAY_CHOICE)
            choices = oracle_choices(cand, *union, keep=rule if self.target == "oracle-corrected" else None)
        elif self.target == "utility":
            choices = np.where(cand.valid[:, UTILITY_SLOT].numpy(), UTILITY_SLOT, STAY_CHOICE)
        else:
            choices = cand.minpos_choice.copy()
            choices[~cand.valid.any(1).numpy()] = STAY_CHOICE
        due = cand.arrived if self.comm_period == 0 else memory.t % self.comm_period == 0
        choices[comm_allowed & due] = COMM_CHOICE
        return choices.astype(np.int64)

    def act(self, actor: FrontierActor, memory: FrontierMemory, view: FrontierView, draws: Draws,
            comm_cells: float, allow_comm: bool = True, union: Union | None = None,
            hold_steps: int = 0) -> FrontierDecision:
        """The teacher's choices carried out by the planner; the decision's log-probabilities are the actor's
        (what imitation raises). A teacher labelling a warm start holds no target (it chooses anew every step);
        `hold_steps` > 0 holds a chosen target as a model does (`hold_or_choose`: strongest-rule-held)."""
        options = frontier_options(actor, memory, view, draws, comm_cells, allow_comm)
        choices = self.choices(options.candidates, memory, options.comm_allowed, union)
        if hold_steps:
            choices = hold_or_choose(options.candidates, memory, view.position, choices, hold_steps)
        return carry_out(options, choices, memory, view, draws)


class TeacherPolicy(FrontierPolicy):
    """The teacher acting on its own, as evaluation runs a policy: the candidates of a frontier policy's rules, its
    random streams (two uniforms a step), the teacher's choices (the actor's logits are not used)."""

    def __init__(self, teacher: Teacher, cfg: EnvConfig, actor: FrontierActor | None = None, **policy):
        super().__init__(actor or FrontierActor(), cfg, **{"name": "teacher", "mode": "greedy", **policy})
        self.teacher = teacher

    @classmethod
    def of(cls, policy: FrontierPolicy, teacher: Teacher) -> TeacherPolicy:
        """The teacher with `policy`'s world, candidate rules, seed and actor."""
        return cls(teacher, policy.cfg, policy.actor, name=f"{policy.name} teacher", seed=policy.seed,
                   allow_comm=policy.allow_comm, rules=policy.rules)

    def decide(self, view: FrontierView, draws: Draws) -> FrontierDecision:
        """The teacher's choices; with `rules.hold_steps` > 0 a chosen target is held as a model's is
        (`hold_or_choose`; only here: a teacher that labels a warm start chooses anew every step)."""
        union = union_of(self.env) if self.teacher.target in ORACLE_TARGETS else None
        return self.teacher.act(self.actor, self.memory, view, draws, self.env.cfg.comm_cells, self.allow_comm,
                                union, self.rules.hold_steps)


STRONGEST_RULE = "strongest-rule"
# every rule the learned frontier models build on (case5_mates' recipe), together
# (the models' held targets are a variant, `strongest-rule-held`: 7 % more steps on large maps, no gain measured)
STRONGEST_RULES = CandidateRules(ghost_steps=20, random_ties=True, mate_windows=True)
HELD_TARGET_STEPS = 8  # how long case5_mates holds a target (its recipe's hold_steps)
HEADING_COST = 4.0  # the heading convention's weight, `strongest-rule-heading` (of 2, 3, 4, 6, 8 measured: docs)


def strongest_rule(cfg: EnvConfig, seed: int = 0) -> TeacherPolicy:
    """The best hand-written policy the project has, `strongest-rule`: the frontier candidates with their memory,
    ghosts of the teammates that left range (20 steps), the teammates' sensing windows and random ties, the utility
    candidate every step (the warm start's teacher) and comm when a teammate arrives in range. No learning: every
    learned model is judged against it."""
    return TeacherPolicy(Teacher("utility", 0), cfg, name=STRONGEST_RULE, seed=seed, rules=STRONGEST_RULES)


STRONGEST_RULE_ORACLE = "strongest-rule-oracle"


def strongest_rule_oracle(cfg: EnvConfig, seed: int = 0) -> TeacherPolicy:
    """A reference bound, never a comparable result: strongest-rule's candidates and comm, with the team-union
    oracle's pick among the candidates (it reads the whole team's map and cells, `oracle.oracle_choices`). What
    a decentralised actor distilled from that oracle (`frontier_learner="dagger"`) could at most reach."""
    return TeacherPolicy(Teacher("oracle", 0), cfg, name=STRONGEST_RULE_ORACLE, seed=seed, rules=STRONGEST_RULES)


# strongest-rule with one of its parts taken out (or, `-held` and `-heading`, a rule added), each by name
# (`dmarl compare --policy strongest-rule --with NAME` measures what that part is worth):
# {name: (the teacher, the candidate rules, what is changed)}
STRONGEST_RULE_ABLATIONS: dict[str, tuple[Teacher, CandidateRules, str]] = {
    f"{STRONGEST_RULE}-no-ghosts": (Teacher("utility", 0), replace(STRONGEST_RULES, ghost_steps=0),
                                    "no ghosts of the teammates that left range"),
    f"{STRONGEST_RULE}-no-windows": (Teacher("utility", 0), replace(STRONGEST_RULES, mate_windows=False),
                                     "the teammates' sensing windows not counted as known"),
    f"{STRONGEST_RULE}-no-random-ties": (Teacher("utility", 0), replace(STRONGEST_RULES, random_ties=False),
                                         "ties broken by the lowest index"),
    f"{STRONGEST_RULE}-minpos-target": (Teacher("minpos", 0), STRONGEST_RULES,
                                        "MinPos's pick among the candidates instead of the utility candidate"),
    f"{STRONGEST_RULE}-held": (Teacher("utility", 0), replace(STRONGEST_RULES, hold_steps=HELD_TARGET_STEPS),
                               f"the models' held targets added: a target kept up to {HELD_TARGET_STEPS} steps"),
    f"{STRONGEST_RULE}-periodic-comm": (Teacher("utility", COMM_PHASES), STRONGEST_RULES,
                                        f"comm every {COMM_PHASES} steps with a teammate in range, not on arrival"),
    f"{STRONGEST_RULE}-heading": (Teacher("utility", 0), replace(STRONGEST_RULES, heading_cost=HEADING_COST),
                                  f"the heading convention added: agent k of n leans towards the angle 2 pi k / n, "
                                  f"up to {HEADING_COST:g} steps of path"),
}


def strongest_rule_ablation(name: str, cfg: EnvConfig, seed: int = 0) -> TeacherPolicy:
    """`strongest-rule` with the part `name` names taken out or added (STRONGEST_RULE_ABLATIONS)."""
    teacher, rules, _what = STRONGEST_RULE_ABLATIONS[name]
    return TeacherPolicy(teacher, cfg, name=name, seed=seed, rules=rules)
