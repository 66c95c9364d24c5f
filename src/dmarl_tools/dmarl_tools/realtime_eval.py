"""Teams on the goal interface in the real-time world (`dmarl realtime`): each robot's brain is the goal interface's
own (`GoalExplorer`, the agent node's core), fed what the robot's SLAM stand-in has mapped at a SLAM rate and its
pose, deciding at its own rate in simulated seconds; its goals drive the robot (`dmarl_sim.realtime`). Teammates
hear each other's poses and shared maps only within comm_range. The learned model and the goal-publishing rules
(nearest frontier: explore_lite's; minpos-gain) run on the same map from the same starts.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dmarl_agent.goal_explorer import RULE_MODEL, GoalExplorer, MapImage, goal_rule_of
from dmarl_agent.policy import FrontierPolicy, load_policy
from dmarl_core.cells import FREE
from dmarl_core.maps import read_map_file
from dmarl_sim.realtime import RealtimeSettings, RealtimeWorld, starts_for


@dataclass(frozen=True)
class Pace:
    """How often the robots' stand-ins and brains act, in simulated seconds."""

    decision_rate: float = 2.0  # the goal interface's default
    map_period: float = 1.0  # a SLAM map update
    share_in_range: bool = False  # a model also shares whenever a teammate is in range (the rules always do)


def run_team(policy_name: str, map_path: Path, starts: list[tuple[float, float]], settings: RealtimeSettings,
             pace: Pace = Pace(), seed: int = 0) -> dict[str, Any]:
    """One team (a learned frontier model, or a rule of GOAL_RULES) from `starts` until the target or the horizon."""
    rule = goal_rule_of(policy_name)
    policy = load_policy(RULE_MODEL if rule else policy_name, seed=seed)
    if not isinstance(policy, FrontierPolicy):
        raise ValueError(f"{policy_name}: the goal interface needs a frontier model")
    pixels, res, (ox, oy, _) = read_map_file(map_path)
    free = np.asarray(pixels) == FREE
    world = RealtimeWorld(free, res, (ox, oy), policy.cfg.cell_size, starts, settings)
    n = len(starts)
    brains = [GoalExplorer(policy, k, map_timeout=0, pose_timeout=0, mate_timeout=1.5 / pace.decision_rate,
                           rule=rule, share_in_range=pace.share_in_range) for k in range(n)]
    shares = exchanges = 0
    decision_s: list[float] = []
    next_map, next_decision = 0.0, 0.0
    reached_at = None
    curve: list[tuple[float, float]] = []
    started = time.perf_counter()
    while world.t < settings.horizon:
        now = world.t
        if now >= next_map - 1e-9:
            for k in range(n):
                brains[k].set_map(MapImage(world.seen[k].copy(), res, (ox, oy)), now)
            next_map += pace.map_period
        if now >= next_decision - 1e-9:
            near = world.in_range()
            for k, brain in enumerate(brains):
                r = world.robots[k]
                brain.set_pose(r.x, r.y, now)
                for j in range(n):
                    if j != k and near[k, j]:
                        brain.hear_mate(j, world.robots[j].x, world.robots[j].y, now)
                d = brain.decide(now)
                decision_s.append(d.seconds)
                if d.share:
                    shares += 1
                    shared = brain.shareable()
                    for j in range(n):
                        if j != k and near[k, j] and shared is not None:
                            brains[j].add_shared(k, shared)
                            exchanges += 1
                if d.goal is not None and (d.goal_changed or world.idle(k)) and d.state == "exploring":
                    world.set_goal(k, *d.goal)
            next_decision += 1.0 / pace.decision_rate
        world.tick()
        coverage = world.coverage()
        if not curve or world.t - curve[-1][0] >= 10.0 - 1e-9:
            curve.append((round(world.t, 1), round(coverage, 4)))
        if coverage >= settings.target:
            reached_at = world.t
            break
    wall = time.perf_counter() - started
    seconds = np.array(decision_s or [0.0])
    return {
        "policy": policy_name, "map": map_path.stem, "agents": n, "success": reached_at is not None,
        "seconds_to_target": round(reached_at if reached_at is not None else settings.horizon, 2),
        "coverage": round(world.coverage(), 4), "distance_m": [round(r.distance, 2) for r in world.robots],
        "goals": [r.goals for r in world.robots], "shares": shares, "exchanges": exchanges,
        "decision_seconds": {"mean": float(seconds.mean()), "p95": float(np.percentile(seconds, 95)),
                             "max": float(seconds.max())},
        "wall_seconds": round(wall, 2), "real_time_factor": round(world.t / wall, 1) if wall > 0 else None,
        "coverage_curve": curve, "trajectories": [r.trajectory[::10] for r in world.robots],
    }


def compare_realtime(policies: list[str], map_path: Path, agents: int, settings: RealtimeSettings,
                     pace: Pace = Pace(), seed: int = 0, log=print) -> dict[str, Any]:
    """Every policy on the same map from the same starts; simulated seconds to the target and their ratios to the
    first policy's."""
    probe = load_policy(RULE_MODEL if goal_rule_of(policies[0]) else policies[0])
    starts = starts_for(map_path, agents, probe.cfg.cell_size, settings.comm_range, seed)
    runs = {}
    for name in policies:
        runs[name] = run_team(name, map_path, starts, settings, pace, seed)
        r = runs[name]
        log(f"{name}: {r['seconds_to_target']:.1f} simulated s to {settings.target:.0%} "
            f"({'reached' if r['success'] else 'not reached'}), {sum(r['distance_m']):.0f} m driven, "
            f"{r['shares']} shares, {r['real_time_factor']} x real time")
    first = runs[policies[0]]["seconds_to_target"]
    return {"map": str(map_path), "agents": agents, "seed": seed, "settings": asdict(settings), "pace": asdict(pace),
            "starts": starts, "runs": runs,
            "ratio_to_first": {k: round(v["seconds_to_target"] / first, 3) for k, v in runs.items()}}


def trajectories_figure(path: Path, map_path: Path, result: dict[str, Any]) -> None:
    """final.png: each policy's robots' trajectories on the map."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pixels, res, (ox, oy, _) = read_map_file(map_path)
    free = np.asarray(pixels) == FREE
    runs = result["runs"]
    fig, axes = plt.subplots(1, len(runs), figsize=(4.5 * len(runs), 4.5), squeeze=False)
    extent = (ox, ox + free.shape[1] * res, oy, oy + free.shape[0] * res)
    for ax, (name, run) in zip(axes[0], runs.items()):
        ax.imshow(free, origin="lower", cmap="gray", extent=extent)
        for k, traj in enumerate(run["trajectories"]):
            if traj:
                xy = np.array(traj)
                ax.plot(xy[:, 0], xy[:, 1], lw=1.2, label=f"robot {k}")
        ax.set_title(f"{name}: {run['seconds_to_target']:.0f} s to {result['settings']['target']:.0%}")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    axes[0][0].legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
