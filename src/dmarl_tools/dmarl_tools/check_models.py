"""Every shipped model re-evaluated on the 25 test maps as `dmarl eval` does, each per-map field compared with its
eval.json: a change that alters behaviour shows here (scripts/check_shipped_evals.py, and a test)."""


import json
from pathlib import Path

from dmarl_agent.policy import load_policy
from dmarl_sim.evaluation import evaluate
from dmarl_sim.metrics import PER_MAP_FIELDS
from dmarl_sim.testmaps import load_testset


def check(model: Path, log=print, maps: int | None = None) -> list[str]:
    """The differences between `model`'s eval.json and a new evaluation of it (none: behaviour kept); with `maps`,
    on the first `maps` test maps only (their per-map fields; the action shares are of the whole set)."""
    saved = json.loads((model / "eval.json").read_text())
    policy = load_policy(model)
    testset = load_testset(limit=maps)
    result = evaluate(policy, policy.cfg.replace(horizon=saved["horizon"]), testset, record=None)
    diffs = [] if len(result["per_map"]) == min(len(testset), len(saved["per_map"])) else ["map count differs"]
    for old, new in zip(saved["per_map"], result["per_map"]):
        for key in ("map", *PER_MAP_FIELDS):
            if old[key] != new[key] and not (isinstance(old[key], float) and abs(old[key] - new[key]) < 1e-9):
                diffs.append(f"{old['map']} {key}: {old[key]} -> {new[key]}")
    if maps is None and saved["action_shares"] != result["action_shares"]:
        diffs.append(f"action shares {saved['action_shares']} -> {result['action_shares']}")
    log(f"{model}: n_steps mean {result['n_steps']['mean']:.2f} (eval.json {saved['n_steps']['mean']:.2f}), "
          f"{len(diffs)} differences")
    return diffs


def shipped_models(models: Path = Path("models")) -> list[Path]:
    """The model folders of `models` that hold an eval.json."""
    return sorted(p.parent for p in models.glob("*/eval.json"))
