"""Re-evaluate every shipped model that has an eval.json on the 25 test maps, as `dmarl eval` does, and compare
every per-map field with the file: a refactor that changes behaviour shows here. Prints one line per model and
exits 1 on any difference. Usage: .venv/bin/python scripts/check_shipped_evals.py [models/NAME ...]"""

import json
import sys
from pathlib import Path

from dmarl_agent.policy import load_policy
from dmarl_sim.evaluation import evaluate
from dmarl_sim.metrics import PER_MAP_FIELDS
from dmarl_sim.testmaps import load_testset


def check(model: Path) -> list[str]:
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
    print(f"{model}: n_steps mean {result['n_steps']['mean']:.2f} (eval.json {saved['n_steps']['mean']:.2f}), "
          f"{len(diffs)} differences", flush=True)
    return diffs


if __name__ == "__main__":
    models = [Path(a) for a in sys.argv[1:]] or sorted(p.parent for p in Path("models").glob("*/eval.json"))
    bad = {str(m): d for m in models if (d := check(m))}
    for m, d in bad.items():
        print(m, *d[:5], sep="\n  ")
    sys.exit(1 if bad else 0)
