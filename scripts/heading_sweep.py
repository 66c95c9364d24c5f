"""The heading convention's weight: strongest-rule with `heading_cost` P (agent k of n leans towards the angle
2 pi k / n, a cell costing up to P steps of path more the further its bearing turns from it) against strongest-rule
on the same maps and starts, for each P given (docs/experiments.md, "The heading convention").

    .venv/bin/python scripts/heading_sweep.py --cost 2 3 4 6 --maps 100
    .venv/bin/python scripts/heading_sweep.py --cost 2 4 8 --family rooms --agents 6 --comm-range 2.5

`strongest-rule-heading` (`dmarl compare --policy strongest-rule-heading`) is P = 4; `--family`, `--agents`,
`--grid-size`, `--comm-range`, `--detection-range` and `--horizon` set the world as they do for `dmarl compare`."""

from __future__ import annotations

import argparse
from dataclasses import replace

from dmarl_core.config import EVAL_HORIZON
from dmarl_sim.testmaps import EVAL_SETS, eval_set_maps
from dmarl_tools.cli import add_world_arguments, world_overrides
from dmarl_tools.compare import compare, report
from dmarl_train.named_policies import make_policy, native_config
from dmarl_train.teacher import STRONGEST_RULE, STRONGEST_RULES, Teacher, TeacherPolicy


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cost", type=float, nargs="+", required=True, help="heading_cost values, steps of path")
    parser.add_argument("--maps", type=int, default=100, help="maps of --family")
    parser.add_argument("--family", choices=tuple(EVAL_SETS), default="paired", help="the evaluation set")
    parser.add_argument("--agents", type=int, default=None, help="team size (default: strongest-rule's world)")
    parser.add_argument("--grid-size", type=int, default=None, help="map side in cells")
    add_world_arguments(parser)
    parser.add_argument("--horizon", type=int, default=EVAL_HORIZON, help="steps before a run counts failed")
    args = parser.parse_args()
    if min(args.maps, args.horizon, args.agents or 1, args.grid_size or 1) < 1:
        parser.error("--maps, --horizon, --agents and --grid-size must be >= 1")
    if min(args.cost) <= 0:
        parser.error(f"--cost values must be > 0, got {args.cost}")
    world = native_config(STRONGEST_RULE).replace(**EVAL_SETS[args.family][0], **world_overrides(args))
    _, cfg = make_policy(STRONGEST_RULE, 0, "random", world)
    cfg = cfg.replace(horizon=args.horizon)
    cases = eval_set_maps(args.family, args.maps, cfg)
    for cost in args.cost:
        reference, _ = make_policy(STRONGEST_RULE, 0, "random", cfg)
        policy = TeacherPolicy(Teacher("utility", 0), cfg, seed=0, rules=replace(STRONGEST_RULES, heading_cost=cost),
                               name=f"strongest-rule + heading_cost {cost:g}")
        print(report(compare(policy, reference, cfg, cases)), flush=True)


if __name__ == "__main__":
    main()
