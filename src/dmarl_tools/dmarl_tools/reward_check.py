"""Does a reward case rank policies as the metric does? For fixed behaviours (MinPos, minpos-gain, the frontier
warm start's teacher) on training-distribution maps, the per-agent discounted return of each reward case (the
paper's four and our team reward, case 5) beside the steps to 90 %, and whether the returns order the policies as
their steps do. RL can only find a behaviour its reward pays for: where a faster explorer earns
less return, no amount of training on that case will prefer it (docs/training.md).
"""

from __future__ import annotations

from dmarl_core.config import REWARD_CASES, EnvConfig
from dmarl_sim.baselines import Baseline
from dmarl_sim.batch_env import BatchEnv
from dmarl_sim.rollout import Rollout
from dmarl_train.run import training_maps
from dmarl_train.teacher import Teacher, TeacherPolicy

POLICIES = ("minpos", "minpos-gain", "frontier-teacher")
MAP_SEED = 123  # a namespace of training_maps no shipped run used for iteration 0 (their seeds are 0-2)


def _policy(name: str, cfg: EnvConfig):
    if name == "frontier-teacher":  # acts by the teacher's rule; the (untrained) actor's logits are not used
        return TeacherPolicy(Teacher(), cfg)
    return Baseline(name, seed=0)


def returns_and_steps(name: str, cfg: EnvConfig, worlds: int, gamma: float) -> tuple[float, float]:
    """Mean over worlds and agents of the discounted return from step 0, and the mean steps to 90 % (horizon if
    not reached), of policy `name` in `cfg` on `worlds` training maps."""
    cases = training_maps(MAP_SEED, 0, cfg, worlds)
    env = BatchEnv(cfg, worlds, autoreset=False)
    env.reset(maps=[c.grid for c in cases], starts=[c.starts for c in cases])
    policy = _policy(name, cfg)
    policy.reset(env)
    rollout = Rollout(env, lambda obs, _t: policy.act(obs), gamma=gamma)
    for step in rollout:
        policy.observe(step.info)
    return rollout.mean_return(), float(rollout.steps_to_target().mean())


TIE = 0.01  # steps within 1 % of each other are a tie: no reward has to order them


def ranks_as_steps(row: dict) -> bool:
    """Every pair of policies whose steps differ by more than TIE is ordered by return (higher) as by steps
    (fewer)."""
    names = sorted(row)
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            sa, sb = row[a]["steps"], row[b]["steps"]
            if abs(sa - sb) > TIE * max(sa, sb) and (sa < sb) != (row[a]["return"] > row[b]["return"]):
                return False
    return True


def reward_check(team_sizes=(2, 4, 8), worlds: int = 16, horizon: int = 400, gamma: float = 0.99,
                 cases=REWARD_CASES, log=print) -> dict:
    """{case: {team size: {policy: {"return": R, "steps": S}, "ranks_as_steps": bool}}}; logs a table."""
    out: dict = {}
    for case in cases:
        out[case] = {}
        for n in team_sizes:
            cfg = EnvConfig(num_agents=n, horizon=horizon, reward_case=case, comm_without_gain_is_stay=False)
            row = {p: dict(zip(("return", "steps"), returns_and_steps(p, cfg, worlds, gamma))) for p in POLICIES}
            out[case][n] = {**row, "ranks_as_steps": ranks_as_steps(row)}
            log(f"case {case}  N={n}  " + "  |  ".join(f"{p} return {v['return']:7.2f} steps {v['steps']:6.1f}"
                                                    for p, v in row.items())
                + f"  |  ranks as steps: {'yes' if ranks_as_steps(row) else 'no'}")
    return out
