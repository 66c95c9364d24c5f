"""Metrics of Sec. III-B: n_steps, Jaccard of local maps (Eq. 16), IG, robustness; plus summaries."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from dmarl_core.cells import UNKNOWN

# One map's record (an episode's end), the per_map schema of every result: field -> type. Both envs build it
# with `episode_record`, evaluation reads it with `map_record`.
PER_MAP_FIELDS: dict[str, type] = {
    "n_steps": int,  # steps taken (to success, or to the horizon)
    "success": bool,  # the team reached the coverage target
    "jaccard": float,  # Eq. 16 over the agents' local maps at the end
    "ig": int,  # cells added to members' global maps by merges, summed over the episode
    "collisions": int,
    "comm_events": int,  # steps at which at least one cluster formed
    "coverage": float,  # share of free cells known to the team
}


def episode_record(**fields: Any) -> dict[str, Any]:
    """The per-map fields of one episode or of several (arrays), checked against PER_MAP_FIELDS."""
    if set(fields) != set(PER_MAP_FIELDS):
        raise ValueError(f"an episode record has the fields {sorted(PER_MAP_FIELDS)}, got {sorted(fields)}")
    return {key: fields[key] for key in PER_MAP_FIELDS}


def map_record(name: str, final: dict[str, Any], i: int | None = None) -> dict[str, Any]:
    """One map's JSON record {"map": name, field: value}: entry i of batched `final` arrays, or a single one."""
    return {"map": name, **{key: kind(final[key] if i is None else final[key][i])
                            for key, kind in PER_MAP_FIELDS.items()}}


def jaccard_of_local_maps(local_maps: np.ndarray) -> np.ndarray:
    """Eq. 16: mean Jaccard index of the known-cell sets over all agent pairs.

    local_maps: (..., N, H, W) int8 with 2 = unexplored. Returns shape (...). One agent gives 1.0.
    """
    known = local_maps != UNKNOWN
    n = known.shape[-3]
    if n < 2:
        return np.ones(known.shape[:-3])
    flat = known.reshape(*known.shape[:-2], -1).astype(np.float32)  # (..., N, HW)
    inter = flat @ np.swapaxes(flat, -1, -2)  # (..., N, N)
    sizes = np.diagonal(inter, axis1=-2, axis2=-1)
    union = sizes[..., :, None] + sizes[..., None, :] - inter
    jac = np.where(union > 0, inter / np.maximum(union, 1), 1.0)
    iu = np.triu_indices(n, k=1)
    return jac[..., iu[0], iu[1]].mean(axis=-1)


def mean_std(values: Sequence[float]) -> dict[str, float | None]:
    arr = np.asarray([v for v in values if v is not None and not math.isnan(v)], dtype=np.float64)
    if arr.size == 0:
        return {"mean": None, "std": None}
    return {"mean": float(arr.mean()), "std": float(arr.std(ddof=1)) if arr.size > 1 else 0.0}


def summarize(per_map: list[dict[str, Any]], horizon: int) -> dict[str, Any]:
    """Table-I metrics over maps. Failed maps count at the horizon in n_steps (censored)."""
    steps = [m["n_steps"] if m["success"] else horizon for m in per_map]
    ok_steps = [m["n_steps"] for m in per_map if m["success"]]
    return {
        "n_steps": {**mean_std(steps), "per_map": steps, "failures_counted_as": horizon},
        "n_steps_successful": {**mean_std(ok_steps), "count": len(ok_steps)},
        "jaccard": mean_std([m["jaccard"] for m in per_map]),
        # IG over the maps where a cluster formed at least once (the paper's Table I gives one
        # sample, std "-", for case 3): cells added to members' global maps by merges, summed.
        "ig": {**mean_std([m["ig"] for m in per_map if m["comm_events"] > 0]),
               "maps_with_comm": sum(m["comm_events"] > 0 for m in per_map)},
        "ig_per_event": mean_std([m["ig"] / m["comm_events"] for m in per_map if m["comm_events"] > 0]),
        "robustness": float(np.mean([m["success"] for m in per_map])) if per_map else None,
        "collisions": mean_std([m["collisions"] for m in per_map]),
        "comm_events": mean_std([m["comm_events"] for m in per_map]),
    }
