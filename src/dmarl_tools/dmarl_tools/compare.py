"""`dmarl compare`: two policies on the same maps and starts, and the paired difference of their steps.

A paired design removes the map-to-map spread (a hard map is hard for both), so a 2 % difference is visible on
100 maps where two independent means would need far more. The interval is a percentile bootstrap over maps
(resampling whole maps, so each resample keeps its pairs), from its own random stream (`seeds.bootstrap_rng`).
Failed runs count at the horizon, as in every summary of the project (`metrics.summarize`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dmarl_core import seeds
from dmarl_core.config import EnvConfig
from dmarl_sim.evaluation import evaluate
from dmarl_sim.testmaps import MapCase

BOOTSTRAP_RESAMPLES = 10_000
CONFIDENCE = 0.95


def paired_difference(steps: np.ndarray, reference: np.ndarray, resamples: int = BOOTSTRAP_RESAMPLES,
                      confidence: float = CONFIDENCE, seed: int = 0) -> dict[str, Any]:
    """Mean of steps - reference over maps and the ratio of the means, each with its percentile bootstrap
    interval. steps, reference: (maps,) per-map steps of the two policies on the same maps."""
    steps, reference = np.asarray(steps, dtype=np.float64), np.asarray(reference, dtype=np.float64)
    if steps.shape != reference.shape or steps.ndim != 1 or len(steps) < 2:
        raise ValueError(f"paired steps need two equal lists of at least 2 maps, got {steps.shape} and "
                         f"{reference.shape}")
    picks = seeds.bootstrap_rng(seed).integers(0, len(steps), size=(resamples, len(steps)))
    diffs = (steps[picks] - reference[picks]).mean(1)
    ratios = steps[picks].mean(1) / reference[picks].mean(1)
    tail = 100 * (1 - confidence) / 2
    return {
        "maps": len(steps),
        "mean_difference": float((steps - reference).mean()),
        "difference_interval": [float(v) for v in np.percentile(diffs, [tail, 100 - tail])],
        "ratio_of_means": float(steps.mean() / reference.mean()),
        "ratio_interval": [float(v) for v in np.percentile(ratios, [tail, 100 - tail])],
        "maps_better": int((steps < reference).sum()), "maps_equal": int((steps == reference).sum()),
        "maps_worse": int((steps > reference).sum()),
        "confidence": confidence, "resamples": resamples,
    }


def compare(policy, reference, cfg: EnvConfig, cases: list[MapCase], seed: int = 0) -> dict[str, Any]:
    """Both policies on `cases` (same maps, same starts, same world `cfg`), their summaries and the paired
    difference of steps (policy minus reference: below 0 is fewer steps; `seed`: the bootstrap's stream)."""
    run, reference_run = (evaluate(p, cfg, cases, record=None) for p in (policy, reference))
    return compare_runs(run, reference_run, cfg, seed=seed)


def compare_runs(run: dict[str, Any], reference: dict[str, Any], cfg: EnvConfig, seed: int = 0) -> dict[str, Any]:
    """`compare` from two `evaluate` results in world `cfg` on the same maps (a reference run can serve several
    policies)."""
    if run["maps"] != reference["maps"] or run["horizon"] != reference["horizon"]:
        raise ValueError("a paired comparison needs both runs on the same maps and horizon")
    summary = [{"policy": r["policy"], "n_steps_mean": r["n_steps"]["mean"], "robustness": r["robustness"]}
               for r in (run, reference)]
    return {"policy": summary[0], "reference": summary[1], "horizon": run["horizon"],
            "num_agents": cfg.num_agents, "grid_size": cfg.grid_size, "maps": run["maps"],
            "paired": paired_difference(np.array(run["n_steps"]["per_map"]),
                                        np.array(reference["n_steps"]["per_map"]), seed=seed),
            "per_map_steps": {"policy": run["n_steps"]["per_map"], "reference": reference["n_steps"]["per_map"]}}


def report(result: dict[str, Any]) -> str:
    """The comparison as a few lines of text."""
    p, r, d = result["policy"], result["reference"], result["paired"]
    lo, hi = d["difference_interval"]
    rlo, rhi = d["ratio_interval"]
    verdict = ("fewer steps" if hi < 0 else "more steps" if lo > 0 else "no difference shown") + \
        f" at {100 * d['confidence']:.0f} %"
    return "\n".join([
        f"{d['maps']} maps, {result['num_agents']} agents, {result['grid_size']} x {result['grid_size']}, "
        f"horizon {result['horizon']} (failures count at the horizon)",
        f"  {p['policy']}: {p['n_steps_mean']:.2f} steps, robustness {p['robustness']:.2f}",
        f"  {r['policy']}: {r['n_steps_mean']:.2f} steps, robustness {r['robustness']:.2f}",
        f"  paired difference {d['mean_difference']:+.2f} steps, {100 * d['confidence']:.0f} % interval "
        f"[{lo:+.2f}, {hi:+.2f}]; ratio {d['ratio_of_means']:.3f} [{rlo:.3f}, {rhi:.3f}]: {verdict}",
        f"  maps better / equal / worse: {d['maps_better']} / {d['maps_equal']} / {d['maps_worse']}",
    ])
