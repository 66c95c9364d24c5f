"""How much minpos-gain's comm schedule matters: minpos-gain communicating every P steps of the shared clock (its
default is 10) against minpos-gain itself on the 100 maps of the `paired` set (or on the trainers' validation
maps), as `dmarl compare` reports it.

    .venv/bin/python scripts/comm_schedule.py 5
    .venv/bin/python scripts/comm_schedule.py 5 --set validation

A measurement for docs/training.md (issue 21), not a tuned baseline: minpos-gain's P is never changed from what
was measured on the paired maps, since that would tune a rule on the maps it is judged on. A schedule for the
learner's warm start (`dmarl train --teacher-comm-period`) is picked on the validation maps instead."""

import argparse

from dmarl_core.config import EVAL_HORIZON
from dmarl_sim.baselines import Baseline
from dmarl_sim.testmaps import eval_set_maps
from dmarl_tools.compare import compare, report
from dmarl_train.named_policies import make_policy, native_config
from dmarl_train.run import validation_maps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("period", type=int, help="steps of the shared clock between two comm decisions (>= 1)")
    parser.add_argument("--maps", type=int, default=100, help="maps of the set")
    parser.add_argument("--set", choices=("paired", "validation"), default="paired",
                        help="the paired maps of `dmarl compare`, or the trainers' validation maps")
    args = parser.parse_args()
    if args.period < 1:
        parser.error(f"period must be >= 1, got {args.period}")
    reference, cfg = make_policy("minpos-gain", 0, "random", native_config("minpos-gain"))
    cfg = cfg.replace(horizon=EVAL_HORIZON)
    policy = Baseline("minpos-gain", comm_period=args.period, seed=0)
    cases = eval_set_maps("paired", args.maps, cfg) if args.set == "paired" else validation_maps(cfg, args.maps)
    result = compare(policy, reference, cfg, cases)
    result["policy"]["policy"] = f"minpos-gain, comm every {args.period} steps"
    print(report(result))


if __name__ == "__main__":
    main()
