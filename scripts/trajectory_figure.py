"""One map, two policies: the team map at the end with every agent's trajectory, side by side, as one PNG.

    .venv/bin/python scripts/trajectory_figure.py --policy case5_mates --with minpos-gain \
        --out docs/figures/learned_vs_minpos_gain.png

Both policies run on the first `--maps` maps of the `paired` set in one batch each, exactly as `dmarl compare`
runs them (same maps, starts and random streams), and the figure shows one of those runs: map `--map I`, or by
default the typical map, the one whose paired difference of steps is nearest the mean difference over all maps
(the map with the largest difference would mostly show one policy's bad luck). It prints what it picked."""

import argparse

import numpy as np

from dmarl_core.config import EVAL_HORIZON
from dmarl_sim.evaluation import evaluate
from dmarl_sim.render import join, run_figure, save_png
from dmarl_sim.testmaps import eval_set_maps
from dmarl_train.named_policies import make_policy, native_config


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", required=True, help="a baseline, a model folder or a shipped model's name")
    parser.add_argument("--with", dest="reference", default="minpos-gain", help="the policy beside it")
    parser.add_argument("--maps", type=int, default=100, help="maps of the paired set both run on")
    parser.add_argument("--map", type=int, help="the map to show (default: the typical one)")
    parser.add_argument("--out", required=True, help="the PNG to write")
    args = parser.parse_args()
    if args.maps < 1 or (args.map is not None and not 0 <= args.map < args.maps):
        parser.error(f"need --maps >= 1 and --map in 0..{args.maps - 1}, got {args.maps}, {args.map}")
    _, cfg = make_policy(args.policy, 0, "random", native_config(args.policy))
    cfg = cfg.replace(horizon=EVAL_HORIZON)
    names = (args.policy, args.reference)

    def fresh(name: str):  # a new policy each run: a baseline's random stream goes on from run to run
        return make_policy(name, 0, "random", cfg)[0]  # as `dmarl compare` makes them

    cases = eval_set_maps("paired", args.maps, cfg)
    runs = [evaluate(fresh(name), cfg, cases, record=None) for name in names]
    steps = [np.array(run["n_steps"]["per_map"], dtype=float) for run in runs]
    difference = steps[0] - steps[1]
    pick = args.map if args.map is not None else int(np.abs(difference - difference.mean()).argmin())
    print(f"paired difference over {args.maps} maps {difference.mean():+.2f}; showing {cases[pick].name}: "
          f"{steps[0][pick]:.0f} against {steps[1][pick]:.0f} steps")
    images = []
    for name in names:
        run = evaluate(fresh(name), cfg, cases, record=pick)  # the same runs again, now keeping map `pick`
        rec = run["_recorded"]
        assert run["n_steps"]["per_map"][pick] == steps[len(images)][pick], "the rerun differs from the first run"
        images.append(run_figure(rec["truth"], rec["team_map"], rec["trajectories"], None, cfg.cell_size,
                                 title=f"{cases[pick].name}: {name}, {run['n_steps']['per_map'][pick]} steps"))
    height = max(image.shape[0] for image in images)
    images = [np.pad(image, ((0, height - image.shape[0]), (0, 0), (0, 0)), constant_values=255) for image in images]
    save_png(args.out, join(images, gap=12))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
