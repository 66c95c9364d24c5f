"""Every shipped model re-evaluated on the 25 test maps as `dmarl eval` does, each per-map field compared with its
eval.json: a change that alters behaviour shows here (scripts/check_shipped_evals.py, and a test)."""


import json
from pathlib import Path

from dmarl_agent.policy import load_policy
from dmarl_sim.evaluation import evaluate
from dmarl_sim.metrics import PER_MAP_FIELDS
from dmarl_sim.testmaps import load_testset


def check(model: Path, log=print) -> list[str]:
    """The differences between `model`'s eval.json and a new evaluation of it (none: behaviour kept)."""
    saved = json.loads((model / "eval.json").read_text())
    policy = load_policy(model)
    result = evaluate(policy, policy.cfg.replace(horizon=saved["horizon"]), load_testset(), record=None)
    diffs = []
    for old, new in zip(saved["per_map"], result["per_map"]):
        for key in ("map", *PER_MAP_FIELDS):
            if old[key] != new[key] and not (isinstance(old[key], float) and abs(old[key] - new[key]) < 1e-9):
                diffs.append(f"{old['map']} {key}: {old[key]} -> {new[key]}")
    if saved["action_shares"] != result["action_shares"]:
        diffs.append(f"action shares {saved['action_shares']} -> {result['action_shares']}")
    log(f"{model}: n_steps mean {result['n_steps']['mean']:.2f} (eval.json {saved['n_steps']['mean']:.2f}), "
          f"{len(diffs)} differences")
    return diffs




def shipped_models(models: Path = Path("models")) -> list[Path]:
    """The model folders of `models` that hold an eval.json."""
    return sorted(p.parent for p in models.glob("*/eval.json"))
