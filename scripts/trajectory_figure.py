"""One map, two policies: the team map at the end with every agent's trajectory, side by side, as one PNG.

    .venv/bin/python scripts/trajectory_figure.py --policy models/case5_frontier --with minpos-gain \
        --map 17 --out docs/figures/learned_vs_minpos_gain.png

`--map I` is map I of the `paired` set (`dmarl compare`'s maps, same starts); without it, the map where the policy
needs the fewest steps relative to the reference, from a `dmarl compare --out` JSON given by `--from`. The figure
says which map it shows and both runs' steps."""

import argparse
import json
from pathlib import Path

import numpy as np

from dmarl_agent.policy import make_policy, native_config
from dmarl_sim.evaluation import EVAL_HORIZON, evaluate
from dmarl_sim.render import join, run_figure, save_png
from dmarl_sim.testmaps import eval_set_maps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", required=True, help="a baseline, a model folder or a shipped model's name")
    parser.add_argument("--with", dest="reference", default="minpos-gain", help="the policy beside it")
    parser.add_argument("--map", type=int, help="index of the map in the paired set")
    parser.add_argument("--from", dest="comparison", type=Path, help="a `dmarl compare --out` JSON to pick from")
    parser.add_argument("--out", type=Path, required=True, help="the PNG to write")
    args = parser.parse_args()
    if (args.map is None) == (args.comparison is None):
        parser.error("give exactly one of --map I and --from COMPARE.json")
    if args.map is None:
        steps = json.loads(args.comparison.read_text())["per_map_steps"]
        gain = np.array(steps["policy"], float) - np.array(steps["reference"], float)
        args.map = int(gain.argmin())
    if args.map < 0:
        parser.error(f"--map must be >= 0, got {args.map}")
    policy, cfg = make_policy(args.policy, 0, "random", native_config(args.policy))  # as `dmarl compare` runs them
    reference, _ = make_policy(args.reference, 0, "random", cfg)
    cfg = cfg.replace(horizon=EVAL_HORIZON)
    case = eval_set_maps("paired", args.map + 1, cfg)[args.map]
    images = []
    for name, run_policy in ((args.policy, policy), (args.reference, reference)):
        run = evaluate(run_policy, cfg, [case], record=0)
        rec = run["_recorded"]
        images.append(run_figure(rec["truth"], rec["team_map"], rec["trajectories"], None, cfg.cell_size,
                                 title=f"{case.name}: {name}, {run['per_map'][0]['n_steps']} steps"))
        print(f"{name}: {run['per_map'][0]['n_steps']} steps on {case.name}")
    height = max(image.shape[0] for image in images)
    images = [np.pad(image, ((0, height - image.shape[0]), (0, 0), (0, 0)), constant_values=255) for image in images]
    save_png(args.out, join(images, gap=12))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
