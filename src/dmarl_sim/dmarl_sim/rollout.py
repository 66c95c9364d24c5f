"""The one episode loop: B worlds of a BatchEnv stepped with a decide function until every world has finished.

Evaluation, both trainers' collection, the ES fitness and `dmarl reward-check` all run it. A world that has
finished takes STAY until the others finish (its record was taken when it finished); what each caller keeps
per step (features, log-probabilities, coverage curves) it takes from the `StepRecord`s the loop yields, and
the loop itself keeps what they share: action shares, per-map records, discounted returns, steps to the target.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dmarl_core.actions import COMM, NUM_MOVES, STAY
from dmarl_core.observation import BatchObs

from .batch_env import BatchEnv
from .metrics import map_record

ACTION_KINDS = ("move", "stay", "comm")


def action_counts(actions: np.ndarray) -> np.ndarray:
    """(3,) int64: how many of `actions` (any shape) are moves, stay, comm."""
    return np.array([(actions < NUM_MOVES).sum(), (actions == STAY).sum(), (actions == COMM).sum()], dtype=np.int64)


def action_shares(counts: np.ndarray) -> dict[str, float]:
    """{"move", "stay", "comm"}: shares of the counted actions (0 each when none was counted)."""
    return dict(zip(ACTION_KINDS, (np.asarray(counts) / max(1, int(np.sum(counts)))).tolist()))


@dataclass
class StepRecord:
    t: int  # index of the step (0 = the first)
    actions: np.ndarray  # (B, N) the actions the worlds took (STAY in worlds that had finished)
    live: np.ndarray  # (B,) bool: the world had not finished before this step
    rewards: np.ndarray  # (B, N)
    terminated: np.ndarray  # (B,) reached the coverage target at this step (or earlier)
    truncated: np.ndarray  # (B,)
    info: dict  # BatchEnv.step's info
    obs: BatchObs  # the observations after the step (views: copy what you keep)


class Rollout:
    """Iterate to run: `for step in Rollout(env, decide): ...`. `env` must have been reset by the caller (the maps
    and starts are theirs) and not autoreset. `decide(obs, t)` gives the (B, N) actions of step t; `names` label
    the per-map records; `gamma` accumulates each agent's discounted return from step 0; `max_steps` stops the
    loop earlier than every world's horizon."""

    def __init__(self, env: BatchEnv, decide: Callable[[BatchObs, int], np.ndarray],
                 names: Sequence[str] | None = None, gamma: float | None = None, max_steps: int | None = None):
        if env.autoreset:
            raise ValueError("a Rollout runs whole episodes: give it a BatchEnv with autoreset=False")
        B = env.num_worlds
        self.env, self.decide, self.gamma = env, decide, gamma
        self.names = list(names) if names is not None else [f"world_{b}" for b in range(B)]
        if len(self.names) != B:
            raise ValueError(f"got {len(self.names)} names for {B} worlds")
        self.max_steps = env.cfg.horizon if max_steps is None else max_steps
        self.done = np.zeros(B, dtype=bool)
        self.counts = np.zeros(3, dtype=np.int64)  # moves, stay, comm of the live worlds
        self.per_map: list[dict[str, Any] | None] = [None] * B
        self.discounted = np.zeros((B, env.num_agents))
        self.steps = 0

    def __iter__(self) -> Iterator[StepRecord]:
        env, obs = self.env, self.env.obs()
        for t in range(self.max_steps):
            if self.done.all():
                return
            live = ~self.done
            actions = np.where(self.done[:, None], STAY, self.decide(obs, t))
            self.counts += action_counts(actions[live])
            obs, rewards, terminated, truncated, info = env.step(actions)
            if self.gamma is not None:
                self.discounted += self.gamma**t * rewards * live[:, None]
            if "final" in info:
                final = info["final"]
                for i, b in enumerate(final["world"]):
                    if live[b]:
                        self.per_map[b] = map_record(self.names[b], final, i)
            self.done |= terminated | truncated
            self.steps = t + 1
            yield StepRecord(t, actions, live, rewards, terminated, truncated, info, obs)

    def run(self) -> Rollout:
        """Run to the end without looking at the steps."""
        for _ in self:
            pass
        return self

    @property
    def shares(self) -> dict[str, float]:
        return action_shares(self.counts)

    def steps_to_target(self) -> np.ndarray:
        """(B,) float: each world's steps to the coverage target, its horizon where it was not reached."""
        horizon = float(self.env.cfg.horizon)
        return np.array([m["n_steps"] if m is not None and m["success"] else horizon for m in self.per_map])

    def mean_return(self) -> float:
        """The discounted return from step 0, averaged over worlds and agents (needs `gamma`)."""
        if self.gamma is None:
            raise ValueError("this Rollout was not given gamma")
        return float(self.discounted.mean())
