"""What the frontier candidates' own rules are worth, without any learning: every agent takes the utility candidate
(the minpos-gain rule over its frontier cells, `dmarl_agent.frontier`) every step and communicates every P steps
of the shared clock when a teammate is in range (or, with P = 0, when a teammate arrives in range), with or without
random ties, ghosts and teammates' windows, on the trainers' validation maps (never the test or paired maps: these
rules are picked here).

    .venv/bin/python scripts/candidate_rules.py --maps 400
    .venv/bin/python scripts/candidate_rules.py --maps 400 --random-ties --ghost-steps 20
    .venv/bin/python scripts/candidate_rules.py --maps 400 --random-ties --ghost-steps 20 --mate-windows --period 0
    .venv/bin/python scripts/candidate_rules.py --maps 400 --random-ties --ghost-steps 20 --oracle team
    .venv/bin/python scripts/candidate_rules.py --maps 400 --model models/case5_mates

A measurement for docs/training.md (issue 21), not a policy: the learned actors start from these candidates."""

import argparse

import numpy as np

from dmarl_agent.frontier_layout import COMM_PHASES, CandidateRules
from dmarl_agent.policy import load_policy
from dmarl_core.cells import UNKNOWN
from dmarl_core.config import EVAL_HORIZON, EnvConfig
from dmarl_sim.evaluation import evaluate
from dmarl_train.run import validation_maps
from dmarl_train.teacher import Teacher, TeacherPolicy


class UtilityRule(TeacherPolicy):
    """The utility candidate every step, comm every `period` steps: the `teacher_target = "utility"` warm start's
    teacher, acting on its own."""

    def __init__(self, cfg: EnvConfig, period: int, seed: int, rules: CandidateRules, shared: str = "none"):
        super().__init__(Teacher("utility", period), cfg, name="utility rule", seed=seed, rules=rules,
                         allow_comm=shared == "none")
        self.shared = shared  # an oracle: "in-range" or "team" maps merged for free before each decision

    def act(self, obs):
        if self.shared != "none":
            B, N = obs.position.shape[:2]
            share_maps(obs, self.env.within if self.shared == "in-range" else np.ones((B, N, N), dtype=bool))
        return super().act(obs)


def share_maps(obs, link: np.ndarray) -> None:
    """What no agent can do, as a bound on what comm could buy: every agent's global map becomes the union of those
    it is chained to by `link` (B, N, N) bool, in place and without a comm step."""
    N = link.shape[1]
    reach = link | np.eye(N, dtype=bool)
    for _ in range(N):
        reach = (reach.astype(np.int64) @ reach.astype(np.int64)) > 0
    maps = obs.maps[:, :, 1]  # (B, N, H, W): 0 free, 1 occupied, 2 unknown, so the union is the minimum
    obs.maps[:, :, 1] = np.where(reach[..., None, None], maps[:, None], UNKNOWN).min(axis=2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maps", type=int, default=400, help="validation maps")
    parser.add_argument("--period", type=int, default=5,
                        help="steps of the shared clock between comm decisions; 0: when a teammate arrives in range")
    parser.add_argument("--ghost-steps", type=int, default=0, help="how long a teammate out of range is simulated")
    parser.add_argument("--random-ties", action="store_true", help="the utility pick breaks ties at random")
    parser.add_argument("--mate-windows", action="store_true",
                        help="the sensing windows of teammates seen in range count as known to the team")
    parser.add_argument("--seed", type=int, default=0, help="the agents' random streams")
    parser.add_argument("--oracle", choices=("none", "in-range", "team"), default="none",
                        help="a bound, not a rule: before each decision every agent's map becomes the union of its "
                             "in-range chain's (or the whole team's) for free, and no agent communicates")
    parser.add_argument("--model", default=None,
                        help="instead of a rule, a frontier model folder (greedy, as `dmarl eval` runs it) on the "
                             "same maps: what its learning adds to the rules it was trained with")
    args = parser.parse_args()
    if args.period < 0 or (args.period and COMM_PHASES % args.period):
        parser.error(f"--period must be 0 or divide {COMM_PHASES}, got {args.period}")
    cfg = EnvConfig().replace(horizon=EVAL_HORIZON)
    if args.model:
        model = load_policy(args.model, cfg, seed=args.seed)
        result = evaluate(model, cfg, validation_maps(cfg, args.maps), record=None)
        print(f"{args.model} ({model.rules}), seed {args.seed}: {result['n_steps']['mean']:.2f} steps on "
              f"{args.maps} validation maps, robustness {result['robustness']:.2f}, comm share "
              f"{result['action_shares']['comm']:.3f}")
        return
    rules = CandidateRules(args.ghost_steps, args.random_ties, args.mate_windows)
    rule = UtilityRule(cfg, args.period, args.seed, rules, args.oracle)
    result = evaluate(rule, cfg, validation_maps(cfg, args.maps), record=None)
    comm = f"every {args.period} steps" if args.period else "on arrival"
    comm = comm if args.oracle == "none" else f"none, maps shared for free ({args.oracle})"
    print(f"utility rule, comm {comm}, {rules}, "
          f"seed {args.seed}: {result['n_steps']['mean']:.2f} steps on {args.maps} validation maps, robustness "
          f"{result['robustness']:.2f}, comm share {result['action_shares']['comm']:.3f}")


if __name__ == "__main__":
    main()
