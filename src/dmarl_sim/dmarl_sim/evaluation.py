"""Run a policy on a fixed list of maps (all at once in a BatchEnv) and compute the Table-I metrics.

A policy is any object with ``reset(env)``, ``act(obs) -> (B, N) actions`` and ``observe(info)``.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from .actions import COMM, NUM_MOVES, STAY
from .batch_env import BatchEnv, BatchObs
from .config import EnvConfig
from .metrics import summarize
from .testmaps import MapCase

EVAL_HORIZON = 1000


class Policy(Protocol):
    name: str

    def reset(self, env: BatchEnv) -> None: ...

    def act(self, obs: BatchObs) -> np.ndarray: ...

    def observe(self, info: dict) -> None: ...


def evaluate(policy: Policy, cfg: EnvConfig, cases: list[MapCase], record: int | None = 0) -> dict[str, Any]:
    """Metrics per map and summarised; `record`: index of a map whose trajectories are kept."""
    if not cases:
        raise ValueError("no maps to evaluate on")
    env = BatchEnv(cfg, len(cases), autoreset=False)
    obs = env.reset(maps=[c.grid for c in cases], starts=[c.starts for c in cases])
    policy.reset(env)
    B = len(cases)
    done = np.zeros(B, dtype=bool)
    per_map: list[dict[str, Any] | None] = [None] * B
    coverage = [[float(env.coverage[b])] for b in range(B)]
    action_counts = np.zeros(3, dtype=np.int64)  # moves, stay, comm
    trajectory = [env.pos[record].copy()] if record is not None else None
    while not done.all():
        actions = policy.act(obs)
        actions = np.where(done[:, None], STAY, actions)
        live = actions[~done]
        action_counts += [(live < NUM_MOVES).sum(), (live == STAY).sum(), (live == COMM).sum()]
        obs, _, terminated, truncated, info = env.step(actions)
        policy.observe(info)
        for b in np.flatnonzero(~done):
            coverage[b].append(float(env.coverage[b]))
        if trajectory is not None and not done[record]:
            trajectory.append(env.pos[record].copy())
        if "final" in info:
            final = info["final"]
            for i, b in enumerate(final["world"]):
                if done[b]:
                    continue
                per_map[b] = {
                    "map": cases[b].name,
                    "n_steps": int(final["n_steps"][i]),
                    "success": bool(final["success"][i]),
                    "jaccard": float(final["jaccard"][i]),
                    "ig": int(final["ig"][i]),
                    "collisions": int(final["collisions"][i]),
                    "comm_events": int(final["comm_events"][i]),
                    "coverage": float(final["coverage"][i]),
                }
                if b == record:
                    record_state = {
                        "global_maps": env.maps[b, :, 1].copy(),
                        "local_maps": env.maps[b, :, 0].copy(),
                        "team_map": env.state()[b, 0].copy(),
                    }
            done |= terminated | truncated
    result: dict[str, Any] = {
        "policy": policy.name,
        "maps": [c.name for c in cases],
        "horizon": cfg.horizon,
        "reward_case": cfg.reward_case,
        **summarize(per_map, cfg.horizon),  # type: ignore[arg-type]
        "per_map": per_map,
        "action_shares": dict(zip(("move", "stay", "comm"), (action_counts / max(1, action_counts.sum())).tolist())),
        "coverage_curves": coverage,
    }
    if trajectory is not None:
        result["_recorded"] = {
            "map": cases[record].name,
            "truth": cases[record].grid,
            "trajectories": np.stack(trajectory, axis=1),  # (N, T+1, 2)
            **record_state,
        }
    return result


def table(results: list[dict[str, Any]]) -> str:
    """A Table-I-like text table."""

    def f(v: float | None, digits: int = 2) -> str:
        return "-" if v is None else f"{v:.{digits}f}"

    head = (
        f"{'policy':<22} {'n_steps mean':>12} {'std':>8} {'J mean':>7} {'std':>5} "
        f"{'IG mean':>8} {'std':>7} {'robust':>6}"
    )
    lines = [head, "-" * len(head)]
    for r in results:
        lines.append(
            f"{r['policy']:<22} {f(r['n_steps']['mean'], 1):>12} {f(r['n_steps']['std'], 1):>8} "
            f"{f(r['jaccard']['mean']):>7} {f(r['jaccard']['std']):>5} {f(r['ig']['mean'], 1):>8} "
            f"{f(r['ig']['std'], 1):>7} {f(r['robustness']):>6}"
        )
    return "\n".join(lines)


def public(result: dict[str, Any]) -> dict[str, Any]:
    """The JSON-serialisable part of a result."""
    return {k: v for k, v in result.items() if not k.startswith("_")}
