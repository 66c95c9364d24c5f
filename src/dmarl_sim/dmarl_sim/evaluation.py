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
PER_MAP_KEYS = ("n_steps", "success", "jaccard", "ig", "collisions", "comm_events", "coverage")
_PER_MAP_TYPES = (int, bool, float, int, int, int, float)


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
                per_map[b] = map_record(cases[b].name, final, i)
                if b == record:
                    record_state = {
                        "global_maps": env.maps[b, :, 1].copy(),
                        "local_maps": env.maps[b, :, 0].copy(),
                        "team_map": env.state()[b, 0].copy(),
                    }
            done |= terminated | truncated
    shares = dict(zip(("move", "stay", "comm"), (action_counts / max(1, action_counts.sum())).tolist()))
    result = result_record(policy.name, cfg, per_map, coverage, shares)  # type: ignore[arg-type]
    if trajectory is not None:
        result["_recorded"] = {
            "map": cases[record].name,
            "truth": cases[record].grid,
            "trajectories": np.stack(trajectory, axis=1),  # (N, T+1, 2)
            **record_state,
        }
    return result


def map_record(name: str, final: dict[str, np.ndarray], i: int) -> dict[str, Any]:
    """One map's metrics from the `final` arrays of BatchEnv (entry i): the per_map schema of every result."""
    return {"map": name, **{key: kind(final[key][i]) for key, kind in zip(PER_MAP_KEYS, _PER_MAP_TYPES)}}


def result_record(policy_name: str, cfg: EnvConfig, per_map: list[dict[str, Any]], coverage_curves: list[list[float]],
                  action_shares: dict[str, float] | None = None) -> dict[str, Any]:
    """The evaluation record (`dmarl eval --out`, eval.json, the deployment's metrics.json): summary over
    maps (Table-I metrics), the per-map records, action shares and coverage curves."""
    return {
        "policy": policy_name,
        "maps": [m["map"] for m in per_map],
        "horizon": cfg.horizon,
        "reward_case": cfg.reward_case,
        **summarize(per_map, cfg.horizon),
        "per_map": per_map,
        "action_shares": action_shares,
        "coverage_curves": coverage_curves,
    }


TABLE_COLUMNS = ("policy", "n_steps mean", "std", "J mean", "std", "IG mean", "std", "robust")


def table_cells(r: dict[str, Any], missing: str = "-") -> list[str]:
    """One result as the Table-I cells: n_steps mean/std, Jaccard mean/std, IG mean/std, robustness."""

    def f(v: float | None, digits: int) -> str:
        return missing if v is None else f"{v:.{digits}f}"

    return [f(r["n_steps"]["mean"], 1), f(r["n_steps"]["std"], 1), f(r["jaccard"]["mean"], 2),
            f(r["jaccard"]["std"], 2), f(r["ig"]["mean"], 1), f(r["ig"]["std"], 1), f(r["robustness"], 2)]


def table(results: list[dict[str, Any]], labels: list[str] | None = None, markdown: bool = False) -> str:
    """The Table-I table of several results: aligned text, or a Markdown table (docs/results.md)."""
    labels = labels or [r["policy"] for r in results]
    if markdown:
        lines = ["| " + " | ".join([*TABLE_COLUMNS[:-1], "robustness"]) + " |", "|" + " --- |" * len(TABLE_COLUMNS)]
        lines += ["| " + " | ".join([label, *table_cells(r, "–")]) + " |" for label, r in zip(labels, results)]
        return "\n".join(lines)
    widths = (22, 12, 8, 7, 5, 8, 7, 6)
    head = " ".join(f"{c:<{w}}" if i == 0 else f"{c:>{w}}" for i, (c, w) in enumerate(zip(TABLE_COLUMNS, widths)))
    lines = [head, "-" * len(head)]
    for label, r in zip(labels, results):
        cells = [label, *table_cells(r)]
        lines.append(" ".join(f"{c:<{w}}" if i == 0 else f"{c:>{w}}" for i, (c, w) in enumerate(zip(cells, widths))))
    return "\n".join(lines)


def public(result: dict[str, Any]) -> dict[str, Any]:
    """The JSON-serialisable part of a result."""
    return {k: v for k, v in result.items() if not k.startswith("_")}
