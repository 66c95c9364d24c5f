"""One agent per process: its actor, its own global map, and range-limited map exchange over DDS.

Each step t the agent takes the simulator's local_map, transmission_map and pose for t, folds its local map
into its global map, chooses an action with its actor (same features, memory and random stream as in
evaluation) and publishes it. When it chooses `comm` it exchanges global maps on /agent_<k>/global_map with
the agents that are within r_c at t (their pose is marked in its transmission map) and chose comm too, in
N-1 relay rounds, so a multi-hop cluster ends with the union of Eq. 1. A map from an agent out of range, for
another step, or malformed, never enters its global map (rejected, counted, logged once per kind).
The pure part is `AgentBrain`; `AgentNode` only wires topics around it.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from dmarl_msgs_py import topics
from dmarl_msgs_py.fileio import atomic_write_json
from dmarl_msgs_py.grid import grid_from_msg, grid_to_msg, pose_to_cell, stamp_of, step_of
from dmarl_msgs_py.msg import AgentAction, Header, OccupancyGrid, PoseStamped, String, Time
from dmarl_msgs_py.node import Node
from dmarl_msgs_py.validate import agent_action, finite_pose, parse_status
from dmarl_sim.actions import COMM
from dmarl_sim.cells import AGENT_IN_RANGE
from dmarl_sim.config import EnvConfig
from dmarl_sim.masks import action_mask

from .policy import AgentMemory, LearnedPolicy, act, load_policy


class AgentBrain:
    """Agent k's decision making without DDS: global map, memory, actor k of the policy, random stream
    [seed, 0, k] (world 0 of evaluation)."""

    def __init__(self, policy: LearnedPolicy, agent_id: int):
        if not 0 <= agent_id < len(policy.actors):
            raise ValueError(f"agent id must be in 0..{len(policy.actors) - 1}, got {agent_id}")
        self.policy, self.cfg, self.k = policy, policy.cfg, agent_id
        self.rng = policy.agent_rng(0, agent_id)
        self.global_map: np.ndarray | None = None
        self.memory: AgentMemory | None = None

    def observe(self, local: np.ndarray, trans: np.ndarray, position: tuple[int, int]) -> None:
        if self.global_map is None:
            self.global_map = local.copy()
            self.memory = AgentMemory(1, *local.shape)
        else:
            np.minimum(self.global_map, local, out=self.global_map)  # own sensing enters the global map
        self.local, self.trans, self.position = local, trans, np.array(position)

    def note_position(self) -> None:
        self.memory.visit(self.position[None])

    def decide(self) -> int:
        maps = np.stack([self.local, self.global_map, self.trans])[None]
        mask = action_mask(self.global_map, self.trans, self.position)[None]
        u = None if self.policy.mode == "greedy" else np.array([self.rng.random()])
        p = self.policy
        return int(act(p.actors[self.k], p.layout, maps, self.position[None], self.memory, mask, u, p.use_masks,
                       self.cfg.num_agents).actions[0])

    def merge(self, other: np.ndarray) -> None:
        np.minimum(self.global_map, other, out=self.global_map)  # Eq. 1: union of known cells


class AgentNode:
    def __init__(self, brain: AgentBrain, num_agents: int, exchange_timeout: float, domain_id: int | None,
                 sim_timeout: float, drop_rate: float = 0.0, drop_seed: int = 0):
        self.brain, self.N, self.k = brain, num_agents, brain.k
        self.node = Node("agent", namespace=topics.agent_ns(self.k), domain_id=domain_id)
        self.log = self.node.logger
        self.exchange_timeout, self.sim_timeout = exchange_timeout, sim_timeout
        self.res = brain.cfg.cell_size
        n, k = self.node, self.k
        self.obs: dict[int, dict] = {}  # step -> {"local", "trans", "pose"}
        self.poses: dict[int, dict[int, tuple[int, int]]] = {}  # step -> agent -> cell
        self.peer_actions: dict[int, dict[int, int]] = {}  # step -> agent -> action
        self.inbox: dict[tuple[int, int], dict[int, np.ndarray]] = {}  # (step, round) -> sender -> map
        self.done = False
        self.step = 0
        self.exchanges = {"sent": 0, "received": 0, "out_of_range": 0, "timeouts": 0, "lost": 0}
        if not 0.0 <= drop_rate < 1.0:
            raise ValueError(f"--drop-rate must be in [0, 1), got {drop_rate}")
        self.drop_rate = drop_rate  # a lossy radio: each received map is lost with this probability
        self.drop_rng = np.random.default_rng([drop_seed, 7, self.k])
        self.action_pub = n.create_publisher(AgentAction, "action")
        self.map_pub = n.create_publisher(OccupancyGrid, "global_map")
        n.create_subscription(OccupancyGrid, "local_map", lambda m: self._on_obs("local", m),
                              validate=self._grid_ok)
        n.create_subscription(OccupancyGrid, "transmission_map", lambda m: self._on_obs("trans", m),
                              validate=self._grid_ok)
        for j in range(num_agents):
            n.create_subscription(PoseStamped, topics.pose(j), lambda m, j=j: self._on_pose(j, m),
                                  validate=finite_pose)
            if j != k:
                n.create_subscription(AgentAction, topics.action(j), lambda m, j=j: self._on_peer_action(j, m),
                                      validate=agent_action(j))
                n.create_subscription(OccupancyGrid, topics.global_map(j), lambda m, j=j: self._on_map(j, m),
                                      validate=self._grid_ok)
        n.create_subscription(String, topics.STATUS, self._on_status, qos="map")
        self.last_heard = time.monotonic()

    # ------------------------------------------------------------------ callbacks

    def _grid_ok(self, msg: OccupancyGrid) -> None:
        grid_from_msg(msg)  # raises GridError (a ValueError) naming the problem

    def _on_obs(self, kind: str, msg: OccupancyGrid) -> None:
        self.last_heard = time.monotonic()
        t = step_of(msg.header.stamp)
        if t < self.step:
            return  # stale
        self.obs.setdefault(t, {})[kind] = grid_from_msg(msg)

    def _on_pose(self, j: int, msg: PoseStamped) -> None:
        t = step_of(msg.header.stamp)
        if t < self.step:
            return
        cell = pose_to_cell(msg, self.res)
        self.poses.setdefault(t, {})[j] = cell
        if j == self.k:
            self.obs.setdefault(t, {})["pose"] = cell

    def _on_peer_action(self, j: int, msg: AgentAction) -> None:
        if msg.step != topics.READY_STEP and msg.step >= self.step:
            self.peer_actions.setdefault(int(msg.step), {})[j] = int(msg.action)

    def _on_map(self, j: int, msg: OccupancyGrid) -> None:
        t, rnd = step_of(msg.header.stamp), int(msg.info.map_load_time.sec)
        if t < self.step:  # a later step's map may arrive while this agent is still finishing step t
            return
        lost = self.drop_rate > 0 and self.drop_rng.random() < self.drop_rate
        self.inbox.setdefault((t, rnd), {})[j] = None if lost else grid_from_msg(msg)

    def _on_status(self, msg: String) -> None:
        self.last_heard = time.monotonic()  # the simulator's heartbeat
        status = parse_status(msg.data)
        if status.get("done"):
            self.done = True

    # ------------------------------------------------------------------ protocol

    def handshake(self, timeout: float) -> None:
        """Wait until every topic this agent talks on is matched, then say ready (step READY_STEP)."""
        end = time.monotonic() + timeout
        subs = self.node.subscriptions
        while time.monotonic() < end:
            pubs_ok = self.action_pub.matched() >= self.N and self.map_pub.matched() >= self.N - 1
            subs_ok = all(len(s.reader.get_matched_publications()) > 0 for s in subs if s.topic != topics.STATUS)
            if pubs_ok and subs_ok:
                break
            self.node.spin_once(0.02)
        else:
            raise TimeoutError(f"agent {self.k}: peers or simulator not matched within {timeout:.0f} s")
        self.action_pub.publish(AgentAction(Header(Time(), "map"), topics.READY_STEP, self.k, 0))

    def in_range(self, t: int) -> list[int]:
        """Agents whose pose at t is marked in this agent's transmission map at t."""
        trans = self.brain.trans
        return [j for j, (y, x) in self.poses.get(t, {}).items() if j != self.k and trans[y, x] == AGENT_IN_RANGE]

    def _wait(self, cond, timeout: float) -> bool:
        self.node.spin(until=cond, timeout_s=timeout)
        return cond()

    def _complete_steps(self) -> list[int]:
        return sorted(t for t, o in self.obs.items() if {"local", "trans", "pose"} <= set(o))

    def _wait_for_sim(self, cond, silence: float) -> bool:
        """Spin until cond() or done; False once the simulator has been silent (no observation, pose or status
        heartbeat) for `silence` seconds."""
        while not (cond() or self.done or self.node.stopping):
            if time.monotonic() - self.last_heard > silence:
                return False
            self.node.spin_once(0.1)
        return True

    def run(self, first_timeout: float = 60.0) -> int:
        self.last_heard = time.monotonic()
        if not self._wait_for_sim(lambda: bool(self._complete_steps()), first_timeout):
            self.log.error(f"no observation from the simulator within {first_timeout:.0f} s: exiting")
            return 4
        if not self.done:
            self.step = self._complete_steps()[0]
            if self.step > 0:
                self.log.info(f"joined a running simulation at step {self.step}; the map is rebuilt from sensing")
        while not self.done and not self.node.stopping:
            if not self._wait_for_sim(lambda: any(s >= self.step for s in self._complete_steps()), self.sim_timeout):
                self.log.error(f"no message from the simulator for {self.sim_timeout:.0f} s at step {self.step}: "
                               "it is gone; exiting")
                return 4
            if self.done:
                self._final_observation(self.step)
                break
            t = self._complete_steps()[-1]  # normally self.step; later only if this agent fell behind
            if t > self.step:
                self.log.warning(f"fell behind: skipping from step {self.step} to {t}")
            o = self.obs.pop(t)
            self.brain.observe(o["local"], o["trans"], o["pose"])
            self.brain.note_position()
            action = self.brain.decide()
            self.action_pub.publish(AgentAction(Header(stamp_of(t), "map"), t, self.k, action))
            if action == COMM:
                self.exchange(t)
            self.step = t + 1
            for table in (self.poses, self.peer_actions, self.obs):
                for old in [s for s in table if s <= t]:
                    del table[old]
            for key in [key for key in self.inbox if key[0] <= t]:
                del self.inbox[key]
        return 0

    def _final_observation(self, t: int) -> None:
        """After the last step the simulator publishes the final observations: fold them in."""
        self._wait(lambda: {"local", "trans", "pose"} <= set(self.obs.get(t, {})), 1.0)
        o = self.obs.get(t, {})
        if {"local", "trans", "pose"} <= set(o):
            self.brain.observe(o["local"], o["trans"], o["pose"])

    def exchange(self, t: int) -> None:
        """Relay rounds 0..N-2 with the in-range agents that chose comm at t."""
        # poses of every agent for t come with the observations; wait briefly for stragglers
        self._wait(lambda: len(self.poses.get(t, {})) >= self.N, self.exchange_timeout)
        near = self.in_range(t)
        self._wait(lambda: all(j in self.peer_actions.get(t, {}) for j in near), self.exchange_timeout)
        partners = [j for j in near if self.peer_actions.get(t, {}).get(j) == COMM]
        if not partners:
            self.exchanges["out_of_range"] += len(self.inbox.get((t, 0), {}))  # never merged
            return
        for rnd in range(self.N - 1):
            msg = grid_to_msg(self.brain.global_map, self.res, stamp_of(t))
            msg.info.map_load_time = Time(rnd, 0)  # the relay round travels in map_load_time.sec
            self.map_pub.publish(msg)
            self.exchanges["sent"] += 1
            ok = self._wait(lambda rnd=rnd: all(j in self.inbox.get((t, rnd), {}) for j in partners),
                            self.exchange_timeout)
            if not ok:
                self.exchanges["timeouts"] += 1
            got = self.inbox.get((t, rnd), {})
            for j, grid in got.items():
                if j not in partners:
                    self.exchanges["out_of_range"] += 1
                elif grid is None:
                    self.exchanges["lost"] += 1  # arrived, but the lossy radio dropped it
                else:
                    self.brain.merge(grid)
                    self.exchanges["received"] += 1


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dmarl_agent", description="one D-MARL agent")
    p.add_argument("--agent-id", type=int, required=True)
    p.add_argument("--policy", type=Path, required=True, help="model folder (models/caseK)")
    p.add_argument("--env-json", default=None,
                   help="the deployed EnvConfig as JSON, checked against the checkpoint's (default: the checkpoint's)")
    p.add_argument("--seed", type=int, default=0, help="seed of the action sampling (the eval seed)")
    p.add_argument("--mode", choices=("sample", "greedy"), default=None, help="default: the model's eval mode")
    p.add_argument("--exchange-timeout", type=float, default=0.5, help="seconds to wait for a partner's map")
    p.add_argument("--sim-timeout", type=float, default=3.0, help="exit when the simulator is silent this long")
    p.add_argument("--startup-timeout", type=float, default=60.0)
    p.add_argument("--out", type=Path, default=None, help="write this agent's final global map and counters (JSON)")
    p.add_argument("--domain", type=int, default=None)
    p.add_argument("--drop-rate", type=float, default=0.0, help="share of received maps lost (a lossy radio)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from .checkpoint import CheckpointError

    try:
        env_cfg = EnvConfig.from_dict(json.loads(args.env_json)) if args.env_json else None
        policy = load_policy(args.policy, env_cfg, seed=args.seed, mode=args.mode)
        torch.set_num_threads(1)
        brain = AgentBrain(policy, args.agent_id)
        agent = AgentNode(brain, policy.cfg.num_agents, args.exchange_timeout, args.domain, args.sim_timeout,
                          drop_rate=args.drop_rate, drop_seed=args.seed)
    except (CheckpointError, ValueError, OSError) as exc:
        print(f"dmarl_agent: error: {exc}", file=sys.stderr)
        return 2
    agent.node.install_signal_handlers()
    try:
        agent.handshake(args.startup_timeout)
        code = agent.run(first_timeout=args.startup_timeout)
    except TimeoutError as exc:
        agent.log.error(str(exc))
        code = 3
    if args.out and brain.global_map is not None:
        atomic_write_json(args.out, {"agent": args.agent_id, "steps": agent.step,
                                     "global_map": brain.global_map.tolist(), "exchanges": agent.exchanges,
                                     "rejected": {f"{t}: {k}": v for (t, k), v in agent.node.rejected.items()}})
    agent.node.close()
    return code


if __name__ == "__main__":
    sys.exit(main())
