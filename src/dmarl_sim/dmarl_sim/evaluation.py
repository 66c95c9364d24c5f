"""Run a policy on a fixed list of maps (all at once in a BatchEnv) and compute the Table-I metrics.

A policy is any object with ``reset(env)``, ``act(obs) -> (B, N) actions`` and ``observe(info)``.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from dmarl_core.config import EnvConfig
from dmarl_core.observation import BatchObs

from .batch_env import BatchEnv
from .metrics import summarize
from .rollout import Rollout, action_shares
from .testmaps import MapCase


class Policy(Protocol):
    name: str

    def reset(self, env: BatchEnv) -> None: ...

    def act(self, obs: BatchObs) -> np.ndarray: ...

    def observe(self, info: dict) -> None: ...


def evaluate(policy: Policy, cfg: EnvConfig, cases: list[MapCase], record: int | None = 0) -> dict[str, Any]:
    """Metrics per map and summarised; `record`: index of a map whose trajectories are kept. Maps of different
    sizes (a folder of map_server maps) run as one batch per size, in the order of their first map; the
    records come back in the order of `cases`."""
    if not cases:
        raise ValueError("no maps to evaluate on")
    shapes = list(dict.fromkeys(c.grid.shape for c in cases))
    if len(shapes) > 1:
        return _evaluate_by_shape(policy, cfg, cases, record, shapes)
    env = BatchEnv(cfg, len(cases), autoreset=False)
    env.reset(maps=[c.grid for c in cases], starts=[c.starts for c in cases])
    policy.reset(env)
    coverage = [[float(env.coverage[b])] for b in range(len(cases))]
    trajectory = [env.pos[record].copy()] if record is not None else None
    record_state: dict[str, np.ndarray] = {}
    rollout = Rollout(env, lambda obs, _t: policy.act(obs), names=[c.name for c in cases])
    for step in rollout:
        policy.observe(step.info)
        for b in np.flatnonzero(step.live):
            coverage[b].append(float(env.coverage[b]))
        if trajectory is not None and step.live[record]:
            trajectory.append(env.pos[record].copy())
            if rollout.done[record]:
                record_state = {"global_maps": env.maps[record, :, 1].copy(),
                                "local_maps": env.maps[record, :, 0].copy(), "team_map": env.state()[record, 0].copy()}
    result = result_record(policy.name, cfg, rollout.per_map, coverage, rollout.shares)  # type: ignore[arg-type]
    result["_action_counts"] = rollout.counts.copy()  # what `merge_parts` adds up
    if trajectory is not None and record is not None:
        result["_recorded"] = {
            "map": cases[record].name,
            "truth": cases[record].grid,
            "trajectories": np.stack(trajectory, axis=1),  # (N, T+1, 2)
            **record_state,
        }
    return result


def _evaluate_by_shape(policy: Policy, cfg: EnvConfig, cases: list[MapCase], record: int | None,
                       shapes: list[tuple[int, int]]) -> dict[str, Any]:
    """`evaluate` over maps of several sizes: one batch per size, merged back in the order of `cases` (the action
    shares weighted by each batch's agent-steps)."""
    per_map: list[Any] = [None] * len(cases)
    curves: list[Any] = [None] * len(cases)
    shares: dict[str, float] = {}
    weight = 0.0
    recorded = None
    for shape in shapes:
        index = [i for i, c in enumerate(cases) if c.grid.shape == shape]
        inner = record if record in index else None
        part = evaluate(policy, cfg, [cases[i] for i in index], None if inner is None else index.index(inner))
        for j, i in enumerate(index):
            per_map[i], curves[i] = part["per_map"][j], part["coverage_curves"][j]
        steps = float(sum(m["n_steps"] for m in part["per_map"]))
        for kind, share in (part["action_shares"] or {}).items():
            shares[kind] = shares.get(kind, 0.0) + share * steps
        weight += steps
        recorded = part.get("_recorded", recorded)
    result = result_record(policy.name, cfg, per_map, curves, {k: v / max(weight, 1.0) for k, v in shares.items()})
    if recorded is not None:
        result["_recorded"] = recorded
    return result


def merge_parts(parts: list[dict[str, Any]], policy_name: str, cfg: EnvConfig, record: int | None = None
                ) -> dict[str, Any]:
    """The evaluation of consecutive parts of a map list (each `evaluate`d on its own, world numbers continued)
    as the one record `evaluate` gives for the whole list: per-map records and curves in order, the action shares
    of the summed counts, the recorded map (`record`, an index into the whole list) from the part that holds it."""
    per_map = [m for p in parts for m in p["per_map"]]
    curves = [c for p in parts for c in p["coverage_curves"]]
    counts: np.ndarray = np.sum([p["_action_counts"] for p in parts], axis=0)
    result = result_record(policy_name, cfg, per_map, curves, action_shares(counts))
    result["_action_counts"] = counts
    if record is not None:
        recorded = [p["_recorded"] for p in parts if "_recorded" in p]
        if recorded:
            result["_recorded"] = recorded[0]
    return result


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
    widths = (max(22, *(len(label) for label in labels)), 12, 8, 7, 5, 8, 7, 6)  # the longest name fits
    head = " ".join(f"{c:<{w}}" if i == 0 else f"{c:>{w}}" for i, (c, w) in enumerate(zip(TABLE_COLUMNS, widths)))
    lines = [head, "-" * len(head)]
    for label, r in zip(labels, results):
        cells = [label, *table_cells(r)]
        lines.append(" ".join(f"{c:<{w}}" if i == 0 else f"{c:>{w}}" for i, (c, w) in enumerate(zip(cells, widths))))
    return "\n".join(lines)


def public(result: dict[str, Any]) -> dict[str, Any]:
    """The JSON-serialisable part of a result."""
    return {k: v for k, v in result.items() if not k.startswith("_")}
