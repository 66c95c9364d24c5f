"""Where a team's steps go: the share of agent-steps spent on comm, on moves that show the team nothing new, and on
moves that do; and of the cells an agent adds to its own map by sensing that a teammate had already seen, how
many that teammate had seen while out of the agent's radio range. For a baseline on the trainers' validation maps.

    .venv/bin/python scripts/step_budget.py minpos-gain --maps 50

A measurement for docs/training.md (issue 21): what ghosts (`dmarl train --ghost-steps`) are meant to cut."""

import argparse

import numpy as np

from dmarl_core.actions import COMM, NUM_MOVES
from dmarl_core.cells import UNKNOWN
from dmarl_core.config import EVAL_HORIZON, EnvConfig
from dmarl_sim.baselines import BASELINES, Baseline
from dmarl_sim.batch_env import BatchEnv
from dmarl_sim.rollout import Rollout
from dmarl_train.run import validation_maps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policy", choices=BASELINES, help="a baseline")
    parser.add_argument("--maps", type=int, default=50, help="validation maps")
    parser.add_argument("--comm-period", type=int, default=10, help="the baseline's comm period")
    args = parser.parse_args()
    cfg = EnvConfig().replace(horizon=EVAL_HORIZON)
    cases = validation_maps(cfg, args.maps)
    B, N = len(cases), cfg.num_agents
    env = BatchEnv(cfg, B, autoreset=False)
    env.reset(maps=[c.grid for c in cases], starts=[c.starts for c in cases])
    policy = Baseline(args.policy, comm_period=args.comm_period, seed=0)
    policy.reset(env)
    comm = travel = productive = 0
    seen_by_mate = {"in range": 0, "out of range": 0}
    local_before = env.maps[:, :, 0] != UNKNOWN  # (B, N, H, W) what each agent has sensed itself
    global_before = env.maps[:, :, 1] != UNKNOWN
    team_before = env.team_known.copy()
    rollout = Rollout(env, lambda obs, _t: policy.act(obs))
    for step in rollout:
        policy.observe(step.info)
        local = env.maps[:, :, 0] != UNKNOWN
        live = np.broadcast_to(step.live[:, None], (B, N))
        team_new = (local & ~local_before & ~team_before[:, None]).reshape(B, N, -1).sum(-1)
        moved = (step.actions < NUM_MOVES) & live
        comm += int(((step.actions == COMM) & live).sum())
        travel += int((moved & (team_new == 0)).sum())
        productive += int((moved & (team_new > 0)).sum())
        sensed = local & ~global_before  # new to the agent's own map by its own sensing
        for k in range(N):
            for j in range(N):
                if j != k:
                    redundant = (sensed[:, k] & local_before[:, j]).reshape(B, -1).sum(-1) * step.live
                    in_range = env.within[:, k, j]
                    seen_by_mate["in range"] += int(redundant[in_range].sum())
                    seen_by_mate["out of range"] += int(redundant[~in_range].sum())
        local_before, global_before, team_before = local, env.maps[:, :, 1] != UNKNOWN, env.team_known.copy()
    total = comm + travel + productive + 1e-9
    redundant = sum(seen_by_mate.values()) + 1e-9
    print(f"{args.policy} (comm every {args.comm_period}) on {args.maps} validation maps: "
          f"{rollout.steps_to_target().mean():.1f} steps; of the agent-steps: comm {comm / total:.3f}, moves that show "
          f"the team nothing new {travel / total:.3f}, moves that do {productive / total:.3f}")
    shares = {where: count / redundant for where, count in seen_by_mate.items()}
    print(f"cells an agent sensed that a teammate had already sensed: {int(redundant)}, of which the teammate was "
          f"in range {shares['in range']:.3f}, out of range {shares['out of range']:.3f}")


if __name__ == "__main__":
    main()
