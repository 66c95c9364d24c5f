"""The simulator node: the world in lockstep with one agent process per robot.

Publishes /map (latched), then every step each agent's local_map, transmission_map and pose (stamped with the
step), waits for every agent's action for that step (an agent whose action does not come within
--action-timeout stays, which is logged and counted), steps the world, and publishes /exploration_status.
At the end it writes the metrics JSON (the schema of `dmarl eval`) plus the trajectories.
The world itself is `BatchEnv` with one world; this module only wires topics around it.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from dmarl_msgs_py import topics
from dmarl_msgs_py.fileio import atomic_write_json
from dmarl_msgs_py.grid import cell_to_pose, grid_to_msg, stamp_of
from dmarl_msgs_py.msg import AgentAction, OccupancyGrid, PoseStamped, String
from dmarl_msgs_py.node import Node
from dmarl_msgs_py.validate import agent_action

from .actions import COMM, NUM_MOVES, STAY
from .batch_env import BatchEnv
from .config import EnvConfig
from .evaluation import map_record, result_record
from .maps import read_map_yaml, sample_starts
from .testmaps import MapCase, generated_case, load_testset


def world_from_args(args: argparse.Namespace, cfg: EnvConfig) -> MapCase:
    """--test-map I (default 0), --map FILE.yaml or --map-seed S. A map file gets the starts that
    `dmarl eval --maps-dir` gives the first map of a folder (SeedSequence([seed, 0]))."""
    if args.map is not None:
        grid = read_map_yaml(args.map).grid
        rng = np.random.default_rng(np.random.SeedSequence([args.seed, 0]))
        return MapCase(args.map.stem, grid, sample_starts(rng, grid, cfg.num_agents, cfg.start_placement,
                                                          cfg.comm_cells))
    if args.map_seed is not None:
        return generated_case(np.random.default_rng(args.map_seed), cfg, f"seed_{args.map_seed}")
    cases = load_testset()
    if not 0 <= args.test_map < len(cases):
        raise ValueError(f"--test-map must be in 0..{len(cases) - 1}, got {args.test_map}")
    return cases[args.test_map]


class SimNode:
    def __init__(self, cfg: EnvConfig, case: MapCase, action_timeout: float, domain_id: int | None):
        self.cfg, self.case = cfg, case
        self.N = cfg.num_agents
        self.node = Node("dmarl_sim", domain_id=domain_id)
        self.log = self.node.logger
        self.env = BatchEnv(cfg, 1, autoreset=False)
        self.env.reset(maps=[case.grid], starts=[case.starts])
        self.action_timeout = action_timeout
        n = self.node
        self.map_pub = n.create_publisher(OccupancyGrid, topics.MAP, qos="map")
        self.status_pub = n.create_publisher(String, topics.STATUS, qos="map")
        self.local_pubs = [n.create_publisher(OccupancyGrid, topics.local_map(k)) for k in range(self.N)]
        self.trans_pubs = [n.create_publisher(OccupancyGrid, topics.transmission_map(k)) for k in range(self.N)]
        self.pose_pubs = [n.create_publisher(PoseStamped, topics.pose(k)) for k in range(self.N)]
        self.actions: dict[int, dict[int, int]] = {}  # step -> agent -> action
        self.ready: set[int] = set()
        self.stale = 0
        for k in range(self.N):
            n.create_subscription(AgentAction, topics.action(k), self._on_action, validate=agent_action(k))
        self.missing: list[dict] = []  # {"agent", "step"} for actions that did not come in time
        self.absent: set[int] = set()
        n.create_timer(0.5, lambda: self.publish_status(False))  # heartbeat while waiting for actions
        self.trajectory = [self.env.pos[0].copy()]
        self.coverage = [float(self.env.coverage[0])]
        self.step_times: list[float] = []
        self.action_counts = np.zeros(3, dtype=np.int64)  # moves, stay, comm (a missing action counts as stay)

    def _on_action(self, msg: AgentAction) -> None:
        if msg.step == topics.READY_STEP:
            self.ready.add(int(msg.agent_id))
            return
        if msg.step != int(self.env.t[0]):
            self.stale += 1  # an action for another step: too late or from the future
            return
        self.actions.setdefault(int(msg.step), {})[int(msg.agent_id)] = int(msg.action)

    def wait_for_agents(self, timeout: float) -> None:
        end = time.monotonic() + timeout
        self.node.spin(until=lambda: len(self.ready) == self.N, timeout_s=timeout)
        if len(self.ready) < self.N and time.monotonic() >= end:
            absent = sorted(set(range(self.N)) - self.ready)
            raise TimeoutError(f"agents {absent} did not report ready within {timeout:.0f} s")

    def publish_observations(self) -> None:
        t = int(self.env.t[0])
        stamp = stamp_of(t)
        l = self.cfg.cell_size
        for k in range(self.N):
            self.local_pubs[k].publish(grid_to_msg(self.env.maps[0, k, 0], l, stamp))
            self.trans_pubs[k].publish(grid_to_msg(self.env.maps[0, k, 2], l, stamp))
            y, x = self.env.pos[0, k]
            self.pose_pubs[k].publish(cell_to_pose(int(y), int(x), l, stamp))

    def publish_status(self, done: bool, **extra) -> None:
        status = {"step": int(self.env.t[0]), "coverage": float(self.env.coverage[0]), "done": done, **extra}
        self.status_pub.publish(String(json.dumps(status)))

    def run(self, horizon: int) -> dict:
        self.map_pub.publish(grid_to_msg(self.case.grid, self.cfg.cell_size))
        result = None
        while result is None:
            if self.node.stopping:
                raise KeyboardInterrupt
            t = int(self.env.t[0])
            start = time.monotonic()
            self.publish_observations()
            # wait for the agents that answered last step; an absent one is not waited for again until it is back
            present = set(range(self.N)) - self.absent
            self.node.spin(until=lambda t=t, p=present: p <= set(self.actions.get(t, {})),
                           timeout_s=self.action_timeout)
            if self.absent:  # a short grace, so an agent that is back is heard
                self.node.spin(until=lambda t=t: len(self.actions.get(t, {})) == self.N, timeout_s=0.1)
            got = self.actions.pop(t, {})
            acts = np.full((1, self.N), STAY, dtype=np.int64)
            for k in range(self.N):
                if k in got:
                    acts[0, k] = got[k]
                    if k in self.absent:
                        self.absent.discard(k)
                        self.log.info(f"agent {k} is back at step {t}")
                else:
                    self.missing.append({"agent": k, "step": t})
                    if k not in self.absent:
                        self.absent.add(k)
                        self.log.warning(f"no action from agent {k} for step {t} within {self.action_timeout} s: "
                                         "it stays until it answers again")
            self.action_counts += [(acts < NUM_MOVES).sum(), (acts == STAY).sum(), (acts == COMM).sum()]
            _, _, term, trunc, info = self.env.step(acts)
            self.trajectory.append(self.env.pos[0].copy())
            self.coverage.append(float(self.env.coverage[0]))
            self.step_times.append(time.monotonic() - start)
            if term[0] or trunc[0] or int(self.env.t[0]) >= horizon:
                final = info.get("final") or self.env.episode_metrics(np.array([0]), term)
                result = {**map_record(self.case.name, final, 0), "success": bool(term[0])}
            else:
                self.publish_status(False)
        self.publish_observations()  # the final observations, so agents hold the final maps too
        self.publish_status(True, n_steps=result["n_steps"], success=result["success"])
        return result

    def metrics(self, per_map: dict, policy: str) -> dict:
        """The evaluation record of `dmarl eval` for this one map, plus what only a deployment has."""
        steps = np.array(self.step_times)
        return {
            **result_record(policy, self.cfg, [per_map], [self.coverage], dict(zip(
                ("move", "stay", "comm"), (self.action_counts / max(1, self.action_counts.sum())).tolist()))),
            "deployed": {
                "missing_actions": self.missing,
                "absent_steps": absent_ranges(self.missing),
                "stale_actions": self.stale,
                "rejected": {f"{t}: {k}": v for (t, k), v in self.node.rejected.items()},
                "steps_per_s": float(len(steps) / steps.sum()) if steps.size else None,
            },
            "trajectories_yx": np.stack(self.trajectory, axis=1).tolist(),  # (N, T+1, 2)
            "global_maps": self.env.maps[0, :, 1].tolist(),
            "truth": self.case.grid.tolist(),
        }


def absent_ranges(missing: list[dict]) -> dict[str, list[list[int]]]:
    """{agent: [[first, last], ...]} runs of consecutive steps without an action."""
    out: dict[str, list[list[int]]] = {}
    for m in missing:
        runs = out.setdefault(str(m["agent"]), [])
        if runs and runs[-1][1] == m["step"] - 1:
            runs[-1][1] = m["step"]
        else:
            runs.append([m["step"], m["step"]])
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dmarl_sim", description=__doc__.splitlines()[0])
    where = p.add_mutually_exclusive_group()
    where.add_argument("--test-map", type=int, default=0, help="index of a shipped test map (default 0)")
    where.add_argument("--map", type=Path, default=None, help="a map_server YAML")
    where.add_argument("--map-seed", type=int, default=None, help="generate a map from this seed")
    p.add_argument("--env-json", default=None, help="EnvConfig as JSON (default: the paper's)")
    p.add_argument("--horizon", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0, help="seed of the starts for --map")
    p.add_argument("--action-timeout", type=float, default=5.0, help="seconds to wait for each agent's action")
    p.add_argument("--startup-timeout", type=float, default=60.0)
    p.add_argument("--policy-name", default="deployed")
    p.add_argument("--out", type=Path, default=None, help="metrics JSON")
    p.add_argument("--domain", type=int, default=None, help="DDS domain (default ROS_DOMAIN_ID, else 0)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        cfg = EnvConfig.from_dict(json.loads(args.env_json)) if args.env_json else EnvConfig()
        cfg = cfg.replace(horizon=args.horizon)
        case = world_from_args(args, cfg)
        sim = SimNode(cfg, case, args.action_timeout, args.domain)
    except (ValueError, OSError) as exc:
        print(f"dmarl_sim: error: {exc}", file=sys.stderr)
        return 2
    sim.node.install_signal_handlers()
    try:
        sim.wait_for_agents(args.startup_timeout)
        sim.log.info(f"{sim.N} agents ready on {case.name}; running")
        result = sim.run(args.horizon)
    except TimeoutError as exc:
        sim.log.error(str(exc))
        return 3
    except KeyboardInterrupt:
        sim.log.info("interrupted")
        sim.publish_status(True, interrupted=True)
        return 130
    metrics = sim.metrics(result, args.policy_name)
    if args.out:
        atomic_write_json(args.out, metrics)
    sim.log.info(f"done: n_steps {result['n_steps']}, success {result['success']}, "
                 f"{len(sim.missing)} missing actions")
    time.sleep(0.3)  # let the final status reach the agents
    sim.node.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
