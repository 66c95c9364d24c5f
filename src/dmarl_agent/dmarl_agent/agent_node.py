"""One agent per process (an rclpy node in /agent_<k>): its actor, its own global map, and range-limited map
exchange over ROS 2 topics.

Each step t the agent takes the simulator's local_map, transmission_map and pose for t, folds its local map
into its global map, chooses an action with its actor (same features, memory and random stream as in
evaluation) and publishes it. When it chooses `comm` it exchanges global maps on /agent_<k>/global_map with
its partners, the agents within r_c at t that chose comm too, as the simulator names them on
/agent_<k>/comm_partners, in N-1 relay rounds (round r stamped r ms into step t), so a multi-hop cluster ends
with the union of Eq. 1.
Every incoming message is checked against the world (the first /map gives its shape, resolution and origin; a
different one later is rejected) and the current step before any state changes; a rejected one is counted and
logged once per kind. Maps, poses and statuses are taken as serialized bytes and refused by their length and
stamp before anything is converted, so a flood of them costs little (docs/reliability.md, "Floods"). The
agent lives by the simulator's observations: it ends at the horizon it was given, or when they stop (exit 0 if
the simulator's status reported the end, else 4); no message is an order to stop.

Parameters: `agent_id`, `policy` (model folder), every EnvConfig field (the deployed world, checked against the
checkpoint's), `seed`, `mode`, `exchange_timeout`, `sim_timeout`, `startup_timeout`, `out`, `drop_rate`.
The pure part is `AgentBrain`; `AgentNode` only wires topics, parameters and the step loop around it.
With `-p interface:=goal` the same executable runs the goal interface for robots with SLAM and nav2 instead
(`goal_node`, docs/deployment.md "On robots").
"""

from __future__ import annotations

import faulthandler
import signal
import sys
import time
from pathlib import Path

import numpy as np
import torch
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid
from rclpy.node import Node
from std_msgs.msg import Int32MultiArray, String

from dmarl_core import seeds
from dmarl_core.actions import COMM
from dmarl_core.config import EVAL_HORIZON, EnvConfig
from dmarl_core.fileio import check_writable, write_result
from dmarl_core.masks import action_mask
from dmarl_msgs_py import ros, timing, topics
from dmarl_msgs_py.exit_codes import ExitCode
from dmarl_msgs_py.grid import (
    FRAME_ID,
    STEP_PERIOD,
    from_wire,
    grid_from_msg,
    grid_to_msg,
    grid_wire_sizes,
    pose_to_cell,
    pose_wire_sizes,
    stamp_of,
    step_and_round_ns,
    transmission_from_msg,
    wire_stamp_ns,
)
from dmarl_msgs_py.params import declare, declare_config, run_time_changes
from dmarl_msgs_py.validate import Rejections, finite_pose, parse_status

from .model_folder import resolve_model
from .policy import EVAL_MODES, DeployedPolicy, FrontierPolicy, load_policy

STEP_NS = int(round(STEP_PERIOD * 1e9))
STEP_WINDOW = 2  # observations may run this many steps ahead of the agent (it is still exchanging for t)
MAX_STATUS_BYTES = 65_536  # a status is a short JSON line; a longer one is refused before it is parsed


class AgentBrain:
    """Agent k's decision making without DDS: global map, memory, the policy's per-agent inference (actor k, or
    the shared frontier actor), random stream [seed, 0, k] (world 0 of evaluation)."""

    def __init__(self, policy: DeployedPolicy, agent_id: int):
        if not 0 <= agent_id < policy.team_size:
            raise ValueError(f"agent id must be in 0..{policy.team_size - 1}, got {agent_id}")
        self.policy, self.cfg, self.k = policy, policy.cfg, agent_id
        self.rng = policy.agent_rng(0, agent_id)
        self.global_map: np.ndarray | None = None
        self.memory = None

    def observe(self, local: np.ndarray, trans: np.ndarray, position: tuple[int, int]) -> None:
        if self.global_map is None:
            self.global_map = local.copy()
            self.memory = self.policy.agent_memory(*local.shape)
        else:
            np.minimum(self.global_map, local, out=self.global_map)  # own sensing enters the global map
        self.local, self.trans, self.position = local, trans, np.array(position)

    def note_position(self) -> None:
        self.policy.moved(self.memory, self.position)

    def known(self) -> np.ndarray:
        """The agent's global map (it has one from its first observation on)."""
        if self.global_map is None:
            raise RuntimeError(f"agent {self.k} has no map before its first observation")
        return self.global_map

    def decide(self) -> int:
        known = self.known()
        mask = action_mask(known, self.trans, self.position)
        return self.policy.decide_one(self.k, self.memory, self.local, known, self.trans, self.position, mask,
                                      self.rng)

    def merge(self, other: np.ndarray) -> None:
        known = self.known()
        np.minimum(known, other, out=known)  # Eq. 1: union of known cells

    def snapshot(self) -> dict:
        """Everything an observation and a decision change (the map, the memory, the random stream, the last
        observation), to go back to with `restore`."""
        import copy

        return copy.deepcopy({name: getattr(self, name) for name in MUTABLE_BRAIN if hasattr(self, name)})

    def restore(self, snapshot: dict) -> None:
        for name, value in snapshot.items():
            setattr(self, name, value)


MUTABLE_BRAIN = ("global_map", "memory", "rng", "local", "trans", "position")


class AgentNode(Node):
    def __init__(self, context, stopper: ros.Stopper | None = None, parameter_overrides=None):
        super().__init__("agent", context=context, parameter_overrides=parameter_overrides or [])
        self.stopper = stopper or ros.Stopper()
        declare(self, "interface", "step", "which interface the agent node runs: step (the lockstep simulator, "
                "this one) or goal (a robot with SLAM and nav2, goal_node)")
        k = self.k = declare(self, "agent_id", -1, "index of this agent (0..num_agents-1)")
        policy_dir = declare(self, "policy", "", "model folder, e.g. models/case4")
        env_cfg = declare_config(self, EnvConfig, EnvConfig(horizon=EVAL_HORIZON))
        seed = declare(self, "seed", 0, "seed of the action sampling (the eval seed)")
        mode = declare(self, "mode", "", f"action choice {EVAL_MODES}; empty: the model's eval mode")
        # the two timeouts may change while the node runs (a slower radio, a loaded machine); all else is read-only
        self.exchange_timeout = declare(self, "exchange_timeout", timing.EXCHANGE_TIMEOUT_S,
                                        "seconds to wait for a partner's map; may change while the node runs",
                                        positive=True, on_change=lambda v: setattr(self, "exchange_timeout", v))
        self.sim_timeout = declare(self, "sim_timeout", timing.SIM_TIMEOUT_S,
                                   "exit when the simulator is silent this long; may change while the node runs",
                                   positive=True, on_change=lambda v: setattr(self, "sim_timeout", v))
        self.startup_timeout = declare(self, "startup_timeout", timing.STARTUP_TIMEOUT_S,
                                       "seconds to wait for simulator and peers", positive=True)
        self.out = declare(self, "out", "", "write this agent's final global map and counters (JSON) here")
        if self.out:
            check_writable(self.out, "parameter out")  # named at start, not after the whole run
        self.drop_rate = declare(self, "drop_rate", 0.0, "share of received maps lost (a lossy radio)")
        self.listeners = declare(self, "listeners", 0, "subscribers beyond the team (a recorder) that this agent's "
                                 "topics must reach before it reports ready")
        if not policy_dir:
            raise ValueError("parameter policy is required (a model folder)")
        if mode and mode not in EVAL_MODES:
            raise ValueError(f"mode must be one of {EVAL_MODES}, got {mode!r}")
        if not 0.0 <= self.drop_rate < 1.0:
            raise ValueError(f"--drop-rate must be in [0, 1), got {self.drop_rate}")
        policy = load_policy(policy_dir, env_cfg, seed=seed, mode=mode or None)
        if isinstance(policy, FrontierPolicy):  # loaded now, before it reports ready (the install compiled them)
            from .frontier_scan import compile_kernels

            if not compile_kernels():
                self.get_logger().warning("compiled the frontier kernels at start-up: this install has no compiled "
                                          "copy (colcon build and scripts/setup.sh make one)")
        self.get_logger().info(f"agent {k}: {resolve_model(policy_dir)} loaded by {Path(__file__).parent}")
        self.horizon = env_cfg.horizon  # the deployed run's horizon (the checkpoint's is its training T)
        self.brain = AgentBrain(policy, k)
        self.N = policy.cfg.num_agents
        if self.get_namespace() != topics.agent_ns(k):
            self.get_logger().warning(f"running in namespace {self.get_namespace()!r}; robots are expected in "
                                      f"{topics.agent_ns(k)} (--ros-args -r __ns:={topics.agent_ns(k)})")
        self.res = policy.cfg.cell_size
        self.world: tuple[int, int] | None = None  # (H, W) from /map
        self.origin = (0.0, 0.0)
        self.grid_bytes: tuple[int, ...] = ()  # the serialized lengths a map of this world has (others: refused)
        self.pose_bytes = pose_wire_sizes()
        self.obs: dict[int, dict] = {}  # step -> {kind of topics.OBSERVATION: its message, decoded}
        self.partners: dict[int, list[int]] = {}  # step -> comm partners the simulator announced
        # (step, round) -> sender -> (its map, lost by the lossy radio)
        self.inbox: dict[tuple[int, int], dict[int, tuple[np.ndarray, bool]]] = {}
        self.conflicting: dict[str, int] = {}  # observation kind -> steps with two different messages of it
        self.ended_at: int | None = None  # the step at which the simulator's status reported the end (a report)
        self.step = 0
        self.sim_step = -1  # newest step the simulator announced (status)
        # after a skip ahead (`run`): the step it came from, and the newest older step heard since, with when
        self.skip_from: int | None = None
        self.behind: tuple[int, float] = (-1, 0.0)
        self.forged_skips = 0  # skips ahead the simulator did not follow: taken back
        self.before_skip: dict | None = None  # the brain as it was before the skip
        self.exchanges = {"sent": 0, "received": 0, "out_of_range": 0, "timeouts": 0, "lost": 0}
        self.drop_rng = seeds.radio_drop_rng(seed, k)  # a lossy radio: each received map lost with drop_rate
        self.rejections = Rejections(self.get_logger())
        # every topic from the one topic table: this agent publishes its own, hears the simulator's to it and the
        # other agents' global maps
        own = topics.AGENT_TOPICS
        self.action_pub = self.create_publisher(own["action"].msg_type, own["action"].full_name(k), own["action"].qos)
        self.map_pub = self.create_publisher(own["global_map"].msg_type, own["global_map"].full_name(k),
                                             own["global_map"].qos)
        # maps and statuses arrive serialized (raw): refused by length and stamp before anything is converted
        self._subscribe(topics.WORLD_TOPICS[topics.MAP], None, self._on_world, raw=True)
        self._subscribe(topics.WORLD_TOPICS[topics.STATUS], None, self._on_status, raw=True)
        self._subscribe(own["local_map"], k, lambda m: self._on_obs("local_map", m), raw=True)
        self._subscribe(own["transmission_map"], k, lambda m: self._on_obs("transmission_map", m, True), raw=True)
        self._subscribe(own["pose"], k, self._on_pose, raw=True)
        self._subscribe(own["comm_partners"], k, self._on_partners)
        for j in range(self.N):
            if j != k:
                self._subscribe(own["global_map"], j, lambda m, j=j: self._on_map(j, m), raw=True)
        self.executor_ = ros.executor_for(self)
        self.last_heard = time.monotonic()

    def _subscribe(self, topic: topics.Topic, k: int | None, handler, raw: bool = False) -> None:
        """Subscribe to `topic` (of agent k, or a world topic when None) with its type and QoS from the table;
        every message passes the rejection guard. `raw`: the handler gets the serialized bytes."""
        name = topic.full_name(k)
        self.create_subscription(topic.msg_type, name, self.rejections.guard(name, handler), topic.reader_qos,
                                 raw=raw)

    def fix_world(self, shape: tuple[int, int], origin: tuple[float, float] = (0.0, 0.0)) -> None:
        """The world this agent lives in, for the rest of its life: the grid shape and the map origin."""
        self.world, self.origin = (int(shape[0]), int(shape[1])), (float(origin[0]), float(origin[1]))
        self.grid_bytes = grid_wire_sizes(self.world)

    # ------------------------------------------------------------------ checks against the world

    def _admit(self, data: bytes) -> tuple[int, int, OccupancyGrid] | None:
        """A serialized map for this world and a step this agent may use: (step, relay round, message), None for a
        stale one. Its length and stamp are checked before it is converted, so a flood costs a compare each."""
        if self.world is None:
            raise ValueError("no world yet: a map before /map arrived")
        if len(data) not in self.grid_bytes:
            raise ValueError(f"wrong size: {len(data)} bytes; a map of this {self.world[0]} x {self.world[1]} world "
                             f"in frame {FRAME_ID!r} is {self.grid_bytes[-1]}")
        t, rnd = step_and_round_ns(wire_stamp_ns(data))
        if not self._step_ok(t):
            return None
        return t, rnd, from_wire(data, OccupancyGrid)

    def _grid(self, msg: OccupancyGrid, agents: bool = False) -> np.ndarray:
        """A map of this world (an occupancy grid of agents when `agents`: the transmission map)."""
        if self.world is None:
            raise ValueError("no world yet: a map before /map arrived")
        decode = transmission_from_msg if agents else grid_from_msg
        return decode(msg, expected_shape=self.world, expected_resolution=self.res)

    def _step_ok(self, t: int) -> bool:
        """A message for step t may change state only if t is the current step or within STEP_WINDOW ahead of
        the newest step known (older ones are stale: dropped silently); further ahead is rejected."""
        if t < self.step:
            if self.skip_from is not None and t >= self.skip_from:  # the team is still where this agent came from
                self.behind = (max(self.behind[0], t), time.monotonic())
            return False
        newest = max(self.step, self.sim_step, self.clock_step())
        if t > newest + STEP_WINDOW:
            raise ValueError(f"step out of window: step {t}, current {self.step}, simulator at {self.sim_step}")
        return True

    def clock_step(self) -> int:
        """The simulator's step from /clock (use_sim_time), -1 before the first tick."""
        ns = self.get_clock().now().nanoseconds
        return int(ns // STEP_NS) if self.get_parameter("use_sim_time").value and ns > 0 else -1

    def _cell(self, msg: PoseStamped) -> tuple[int, int]:
        finite_pose(msg)
        y, x = pose_to_cell(msg, self.res, self.origin)
        if self.world is None or not (0 <= y < self.world[0] and 0 <= x < self.world[1]):
            raise ValueError(f"pose off the map: cell ({y}, {x}) outside {self.world}")
        return y, x

    # ------------------------------------------------------------------ callbacks

    def _on_world(self, data: bytes) -> None:
        """The world is fixed by the first /map that fits this agent's parameters (its resolution is the policy's
        cell size); a /map that differs later (shape, origin) is rejected and counted, never adopted."""
        if self.world is not None and len(data) not in self.grid_bytes:
            raise ValueError(f"world changed: a /map of {len(data)} bytes, this run's world is {self.world}")
        msg = from_wire(data, OccupancyGrid)
        grid = grid_from_msg(msg, expected_resolution=self.res)
        origin = (float(msg.info.origin.position.x), float(msg.info.origin.position.y))
        if not all(np.isfinite(origin)):
            raise ValueError(f"bad map origin: {origin}")
        if self.world is not None:
            if (grid.shape, origin) != (self.world, self.origin):
                raise ValueError(f"world changed: /map is {grid.shape} at origin {origin}, this run's world is "
                                 f"{self.world} at {self.origin}")
            return  # the same world again (a late-joining reader's latched copy)
        if grid.shape != (self.brain.cfg.grid_size,) * 2:
            n = self.brain.cfg.grid_size
            self.get_logger().warning(f"the world is {grid.shape[0]} x {grid.shape[1]} cells; this policy was trained "
                                      f"on {n} x {n} maps and may explore worse here")
        self.fix_world(grid.shape, origin)

    def _on_obs(self, kind: str, data: bytes, agents: bool = False) -> None:
        admitted = self._admit(data)
        if admitted is not None:
            t, _, msg = admitted
            grid = self._grid(msg, agents)
            self.last_heard = time.monotonic()
            self._keep_first(t, kind, grid)

    def _keep_first(self, t: int, kind: str, value) -> None:
        """One observation of each kind per step: a second, different one means someone else speaks for the
        simulator; the first is kept and the conflict counted (reported in this agent's result)."""
        step = self.obs.setdefault(t, {})
        if kind not in step:
            step[kind] = value
        elif not np.array_equal(step[kind], value):
            self.conflicting[kind] = self.conflicting.get(kind, 0) + 1

    def _on_pose(self, data: bytes) -> None:
        if len(data) not in self.pose_bytes:
            raise ValueError(f"wrong size: a pose of {len(data)} bytes, one in frame {FRAME_ID!r} is "
                             f"{self.pose_bytes[-1]}")
        t = step_and_round_ns(wire_stamp_ns(data))[0]
        if self._step_ok(t):
            cell = self._cell(from_wire(data, PoseStamped))
            self.last_heard = time.monotonic()
            self._keep_first(t, "pose", cell)

    def _on_partners(self, msg: Int32MultiArray) -> None:
        step, partners = topics.parse_partners(msg, self.N)
        if self.k in partners:
            raise ValueError(f"bad partners: agent {self.k} listed as its own partner")
        if self._step_ok(step):
            self.partners[step] = partners

    def _on_map(self, j: int, data: bytes) -> None:
        admitted = self._admit(data)
        if admitted is None:  # a later step's map may arrive while this agent is still finishing step t
            return
        t, rnd, msg = admitted
        if not 0 <= rnd < max(1, self.N - 1):
            raise ValueError(f"relay round out of range: {rnd}")
        grid = self._grid(msg)
        got = self.inbox.setdefault((t, rnd), {})
        if j in got:  # one map per sender, step and round: the first is kept, a different second one counted
            if not np.array_equal(got[j][0], grid):
                self.conflicting["global_map"] = self.conflicting.get("global_map", 0) + 1
            return
        lost = self.drop_rate > 0 and self.drop_rng.random() < self.drop_rate
        got[j] = (grid, lost)

    def _on_status(self, data: bytes) -> None:
        if len(data) > MAX_STATUS_BYTES:
            raise ValueError(f"bad status: {len(data)} bytes, a status is at most {MAX_STATUS_BYTES}")
        msg = from_wire(data, String)
        status = parse_status(msg.data)
        step = status.get("step")
        if not (isinstance(step, int) and not isinstance(step, bool) and step >= 0):
            raise ValueError(f"bad status: no whole step in {msg.data[:80]!r}")
        if step + 1 < self.step:
            return  # stale
        self.last_heard = time.monotonic()  # the simulator's heartbeat
        self.sim_step = max(self.sim_step, step)
        if status.get("done") is True and step >= self.step - 1:
            # only ever a report: the agent's life follows its observations (it ends at its horizon, or when they
            # stop); this says whether silence after them is the end of the run (exit 0) or a lost simulator
            self.ended_at = step

    def run_ended(self) -> bool:
        """The simulator reported the end of the run at the newest step this agent has taken or after it."""
        return self.ended_at is not None and self.ended_at >= self.step - 1

    # ------------------------------------------------------------------ protocol

    @property
    def stopping(self) -> bool:
        return self.stopper.stopping

    def spin_until(self, cond, timeout_s: float | None) -> bool:
        return ros.spin_until(self.executor_, cond, timeout_s, stop=lambda: self.stopping)

    def handshake(self, timeout: float) -> None:
        """Wait until the simulator and every peer are matched on the topics this agent talks on, then say ready
        (step READY_STEP)."""
        k = self.k

        def matched() -> bool:
            if self.world is None or self.action_pub.get_subscription_count() < 1 + self.listeners:
                return False  # the simulator (and a recorder) read this agent's actions
            if self.map_pub.get_subscription_count() < self.N - 1 + self.listeners:
                return False
            own = [topics.local_map(k), topics.transmission_map(k), topics.MAP]
            # the simulator is there; another publisher beside it (an outsider on the domain) does not hold the
            # run back: what it sends is checked, and a second message for a step is counted as a conflict
            return (all(self.count_publishers(t) >= 1 for t in own)
                    and all(self.count_publishers(topics.global_map(j)) > 0 for j in range(self.N) if j != k))

        if not self.spin_until(matched, timeout):
            if self.stopping:
                raise KeyboardInterrupt
            raise TimeoutError(f"agent {k}: simulator or peers not matched within {timeout:.0f} s")
        crowded = [t for t in (topics.local_map(k), topics.transmission_map(k), topics.MAP)
                   if self.count_publishers(t) > 1]
        if crowded:
            self.get_logger().warning(f"more than one publisher on {crowded}: someone beside the simulator speaks "
                                      "there; its messages are checked and any second one for a step is reported")
        self.action_pub.publish(topics.action_msg(topics.READY_STEP, k, 0))

    def _complete_steps(self) -> list[int]:
        return sorted(t for t, o in self.obs.items() if set(topics.OBSERVATION) <= set(o))

    def _wait_for_sim(self, cond, silence: float) -> bool:
        """Spin until cond(); False once the simulator has been silent (no observation, pose or status) for
        `silence` seconds of this process's own running time, judged only after draining what is queued (a
        stopped process catches up first)."""
        while not (cond() or self.stopping):
            if time.monotonic() - self.last_heard > silence:
                self._drain()  # what is queued first: a process that was stopped catches up before it judges
                if cond() or time.monotonic() - self.last_heard > silence:
                    return cond()
            before = time.monotonic()
            self.executor_.spin_once(timeout_sec=0.1)
            now = time.monotonic()
            if now - before > 1.0:  # a spin waits 0.1 s: this process was stopped (or starved) and could not
                # listen, which is not the simulator's silence; its peers may need a moment to match it again
                self.get_logger().warning(f"this process did not run for {now - before:.1f} s")
                self.last_heard = min(now, self.last_heard + now - before)
        return True

    def _drain(self, limit_s: float = 2.0) -> None:
        """Take every message queued (at most `limit_s`: a flood never empties), then wait briefly for more."""
        end = time.monotonic() + limit_s
        while ros.take_all(self.executor_) and time.monotonic() < end:
            pass
        self.spin_until(None, 0.3)

    def run(self, first_timeout: float = 60.0) -> int:
        """The step loop. It ends at the horizon this agent was given (after folding in the final observation), or
        when the simulator's observations stop: exit OK if the simulator reported the end, else SIMULATOR_GONE. No
        message is an order to stop."""
        self.last_heard = time.monotonic()
        if not self._wait_for_sim(lambda: bool(self._complete_steps()), first_timeout):
            self.get_logger().error(f"no observation from the simulator within {first_timeout:.0f} s: exiting")
            return ExitCode.SIMULATOR_GONE
        if self.stopping:
            return ExitCode.INTERRUPTED
        self.step = self._complete_steps()[0]
        if self.step > 0:
            self.get_logger().info(f"joined a running simulation at step {self.step}; the map is rebuilt from sensing")
        while not self.stopping:
            if not self._wait_for_sim(lambda: any(s >= self.step for s in self._complete_steps()), self.sim_timeout):
                if self._back_from_a_forged_skip():
                    continue
                if self.run_ended():
                    self.get_logger().info(f"the run ended at step {self.ended_at}; done")
                    return 0
                self.get_logger().error(f"no message from the simulator for {self.sim_timeout:.0f} s at step "
                                        f"{self.step}: it is gone; exiting")
                return ExitCode.SIMULATOR_GONE
            if self.stopping:
                break
            t = self._complete_steps()[-1]  # normally self.step; later only if this agent fell behind
            if t > self.step:
                self.get_logger().warning(f"fell behind: skipping from step {self.step} to {t}")
                self.skip_from, self.behind = self.step, (-1, 0.0)
                self.before_skip = self.brain.snapshot()  # a forged step must leave nothing in the map
            o = self.obs.pop(t)
            self.brain.observe(o["local_map"], o["transmission_map"], o["pose"])
            if t >= self.horizon:  # the final observation of a run cut at its horizon: nothing is left to decide
                if self.skip_from is not None:  # skipped to it: the end only if the team does not go on behind
                    self.step = t + 1  # messages of older steps are behind it from now
                    self._wait_for_sim(lambda: self.behind[0] >= 0, self.sim_timeout)
                    if self._back_from_a_forged_skip():
                        continue
                self.step = t
                return 0
            self.brain.note_position()
            action = self.brain.decide()
            self.action_pub.publish(topics.action_msg(t, self.k, action))
            if action == COMM:
                self.exchange(t)
            self.step = t + 1
            for table in (self.partners, self.obs):
                for old in [s for s in table if s <= t]:
                    del table[old]
            for key in [key for key in self.inbox if key[0] <= t]:
                del self.inbox[key]
        return ExitCode.INTERRUPTED

    def _back_from_a_forged_skip(self) -> bool:
        """After a skip ahead that nothing followed: if the simulator's and the peers' messages of the older steps
        went on meanwhile (within sim_timeout), the step skipped to was not the simulator's (a forged status and
        observation far ahead); go back to the newest step heard, counted (`forged_skips`), and wait for it."""
        step, heard = self.behind
        if self.skip_from is None or step < 0 or time.monotonic() - heard > self.sim_timeout:
            return False
        self.get_logger().warning(f"the step skipped to ({self.step - 1}) was not the simulator's, which goes on at "
                                  f"step {step}: a forged message; back to that step")
        self.forged_skips += 1
        if self.before_skip is not None:
            self.brain.restore(self.before_skip)
        self.step = self.sim_step = step
        self.skip_from, self.behind = None, (-1, 0.0)
        for old in [s for s in self.obs if s > step + STEP_WINDOW]:
            del self.obs[old]
        return True

    def exchange(self, t: int) -> None:
        """Relay rounds 0..N-2 with the in-range agents that chose comm at t."""
        # the simulator names the partners once it has every present agent's action for t (after the run's final
        # observation it names none: the run is over, which is no timeout)
        # an observation two steps past t says the simulator left this agent behind (it was late or cut off): the
        # partners of t were sent while it could not hear them and will not come again (a status says nothing
        # here: anyone can send one)
        passed = lambda: any(s > t + 1 for s in self._complete_steps())  # noqa: E731
        self.spin_until(lambda: t in self.partners or passed(), self.sim_timeout)
        if t not in self.partners and not self.run_ended():
            self.exchanges["timeouts"] += 1
        partners = self.partners.get(t, [])
        if not partners:
            self.exchanges["out_of_range"] += len(self.inbox.get((t, 0), {}))  # never merged
            return
        for rnd in range(self.N - 1):
            self.map_pub.publish(grid_to_msg(self.brain.known(), self.res, stamp_of(t, rnd),
                                             origin_xy=self.origin))
            self.exchanges["sent"] += 1
            ok = self.spin_until(lambda rnd=rnd: all(j in self.inbox.get((t, rnd), {}) for j in partners),
                                 self.exchange_timeout)
            if not ok:
                self.exchanges["timeouts"] += 1
            for j, (grid, lost) in self.inbox.get((t, rnd), {}).items():
                if j not in partners:
                    self.exchanges["out_of_range"] += 1
                elif lost:
                    self.exchanges["lost"] += 1  # arrived, but the lossy radio dropped it
                else:
                    self.brain.merge(grid)
                    self.exchanges["received"] += 1

    def write_result(self) -> bool:
        """agent_k.json (`out`): False if it could not be written (what was lost is logged)."""
        if self.out and self.brain.global_map is not None:
            return write_result(self.out, {"agent": self.k, "steps": self.step,
                                         "global_map": self.brain.global_map.tolist(), "exchanges": self.exchanges,
                                         "rejected": self.rejections.as_dict(), "conflicting": self.conflicting,
                                         "parameter_changes": run_time_changes(self),
                                         "forged_skips": self.forged_skips,
                                         "max_rss_mib": ros.max_rss_mib(), "cpu_s": ros.cpu_seconds()},
                                self.get_logger().error, f"agent {self.k}'s final map and counters")
        return True


def make_agent_node(context, stopper: ros.Stopper) -> Node:
    """The agent node of the interface it is started with: this lockstep one (default) or the goal one."""
    from .goal_node import GoalAgentNode, interface_of

    if interface_of(context) == "goal":
        return GoalAgentNode(context, stopper)
    return AgentNode(context, stopper)


def main(args: list[str] | None = None) -> int:
    from .goal_node import GoalAgentNode
    from .model_folder import CheckpointError

    # a launcher whose simulator gives up at start-up asks each silent agent where it is (processes.where_stuck)
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    torch.set_num_threads(1)
    started = ros.start_node("dmarl_agent", args, make_agent_node, (CheckpointError, ValueError, OSError))
    if isinstance(started, int):
        return started
    agent, context, _stopper = started
    if isinstance(agent, GoalAgentNode):
        code = agent.run()
        if not agent.write_result() and code == ExitCode.OK:
            code = ExitCode.RESULT_NOT_WRITTEN
        return ros.close_and_exit([agent], context, code)
    try:
        agent.handshake(agent.startup_timeout)
        code = agent.run(first_timeout=agent.startup_timeout)
    except TimeoutError as exc:
        agent.get_logger().error(str(exc))
        code = ExitCode.STARTUP_TIMEOUT
    except KeyboardInterrupt:
        code = ExitCode.INTERRUPTED
    if not agent.write_result() and code == ExitCode.OK:
        code = ExitCode.RESULT_NOT_WRITTEN
    return ros.close_and_exit([agent], context, code)


if __name__ == "__main__":
    sys.exit(main())
