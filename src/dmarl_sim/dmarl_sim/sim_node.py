"""The simulator node (rclpy): the world in lockstep with one agent node per robot.

Publishes /map (latched), then every step /clock (simulation time), each agent's local_map, transmission_map
and pose (stamped with the step), waits for the actions of the agents that are present, steps the world and
publishes /exploration_status. An agent whose action does not come within `action_timeout` stays and is then
absent: it is not waited for again (the team runs at full speed) until it publishes an action again. At the
end it writes the metrics JSON (the `dmarl eval` record) plus the trajectories.

Parameters (`--ros-args -p name:=value` or a params file): every EnvConfig field (the world; `horizon` defaults
to 1000 here), `test_map` | `map` | `map_seed`, `seed`, `action_timeout`, `startup_timeout`, `policy_name`, `out`.
The world itself is `BatchEnv` with one world; this node only wires topics, parameters and timers around it.
"""

from __future__ import annotations

import json
import select
import socket
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import String

from dmarl_core import seeds
from dmarl_core.actions import COMM, NUM_ACTIONS, STAY
from dmarl_core.config import EVAL_HORIZON, EnvConfig
from dmarl_core.fileio import check_writable
from dmarl_core.maps import read_map_yaml, sample_starts
from dmarl_msgs_py import radio_channel, ros, timing, topics
from dmarl_msgs_py.exit_codes import ExitCode
from dmarl_msgs_py.grid import cell_to_pose, grid_to_msg, stamp_of, transmission_to_msg
from dmarl_msgs_py.params import declare, declare_config, run_time_changes
from dmarl_msgs_py.validate import Rejections

from .batch_env import BatchEnv
from .evaluation import result_record
from .metrics import map_record
from .render import write_run_results
from .rollout import action_counts, action_shares
from .testmaps import MapCase, generated_case, load_testset

BACK_WINDOW = 20  # an absent agent's action for one of the last this many steps says it is back
STATUS_EVERY = 10  # steps between two /exploration_status messages (besides changes, the heartbeat and the end)


def choose_world(cfg: EnvConfig, test_map: int, map_file: str, map_seed: int, seed: int,
                 report: Callable[[str], None] = lambda _line: None) -> tuple[MapCase, tuple[float, float]]:
    """The map and starts (and the map's origin): `map` (a map_server YAML; its starts are the ones `dmarl eval
    --maps-dir` gives the first map of a folder), else `map_seed` >= 0, else shipped test map `test_map`."""
    if map_file and map_seed >= 0:
        raise ValueError("give either map or map_seed, not both")
    if map_file:
        loaded = read_map_yaml(map_file, cfg.cell_size)  # resampled to the policy's cells (notes say how)
        for note in loaded.notes:
            report(f"map {map_file}: {note}")
        starts = sample_starts(seeds.map_file_starts_rng(seed, 0), loaded.grid, cfg.num_agents, cfg.start_placement,
                               cfg.comm_cells)
        return MapCase(Path(map_file).stem, loaded.grid, starts), (loaded.origin[0], loaded.origin[1])
    if map_seed >= 0:
        return generated_case(seeds.generated_map_rng(map_seed), cfg, f"seed_{map_seed}"), (0.0, 0.0)
    cases = load_testset()
    if not 0 <= test_map < len(cases):
        raise ValueError(f"test_map must be in 0..{len(cases) - 1}, got {test_map}")
    if len(cases[test_map].starts) != cfg.num_agents:
        raise ValueError(f"test map {test_map} has starts for {len(cases[test_map].starts)} agents, the world "
                         f"has num_agents={cfg.num_agents}; use map_seed or map")
    return cases[test_map], (0.0, 0.0)


class SimNode(Node):
    def __init__(self, context, stopper: ros.Stopper):
        super().__init__("dmarl_sim", context=context)
        self.get_logger().info(f"the simulator of {Path(__file__).parent}")  # which copy runs
        self.stopper = stopper
        self.cfg = declare_config(self, EnvConfig, EnvConfig(horizon=EVAL_HORIZON))
        test_map = declare(self, "test_map", 0, "index of a shipped test map (used without map and map_seed)")
        map_file = declare(self, "map", "", "a map_server YAML, resampled to cell_size (maps.read_map_yaml)")
        map_seed = declare(self, "map_seed", -1, "generate the map from this seed (>= 0)")
        seed = declare(self, "seed", 0, "seed of the start cells on a map file")
        self.action_timeout = declare(self, "action_timeout", timing.ACTION_TIMEOUT_S,
                                      "seconds to wait for an agent's action before it counts as absent (it stays); "
                                      "may change while the node runs", positive=True,
                                      on_change=lambda v: setattr(self, "action_timeout", v))
        self.startup_timeout = declare(self, "startup_timeout", timing.STARTUP_TIMEOUT_S,
                                       "seconds to wait for every agent to be ready", positive=True)
        self.policy_name = declare(self, "policy_name", "deployed", "label of the run in the metrics")
        self.out = declare(self, "out", "", "write the metrics JSON here")
        if self.out:
            check_writable(self.out, "parameter out")  # named at start, not after the whole run
        self.listeners = declare(self, "listeners", 0, "subscribers beyond the team (a recorder) that every "
                                 "topic must reach before step 0")
        self.radio = declare(self, "radio", False, "a network enforces the radio range (dmarl launch --hosts): "
                             "send the direct links to the radio when they change and wait until they are in force "
                             "before naming partners, so a map can only arrive where the radio carries it")
        radio_fd = declare(self, "radio_fd", -1, "with radio: the private channel to the radio, a socket this "
                           "process inherited from the launcher (no topic: no one else can set the links)")
        if self.radio and radio_fd < 0:
            raise ValueError("parameter radio needs radio_fd, the socket the launcher's radio hands this process "
                             "(dmarl launch --hosts)")
        self.case, self.origin = choose_world(self.cfg, test_map, map_file, map_seed, seed,
                                              report=self.get_logger().info)
        self.N = self.cfg.num_agents
        self.env = BatchEnv(self.cfg, 1, autoreset=False)
        self.env.reset(maps=[self.case.grid], starts=[self.case.starts])
        self.rejections = Rejections(self.get_logger())
        world = topics.WORLD_TOPICS
        self.map_pub, self.status_pub, self.clock_pub = (
            self.create_publisher(world[name].msg_type, name, world[name].qos)
            for name in (topics.MAP, topics.STATUS, topics.CLOCK))
        self.map_pub.publish(grid_to_msg(self.case.grid, self.cfg.cell_size, origin_xy=self.origin))  # latched
        # every per-agent topic the simulator publishes, from the one topic table: kind -> [publisher of agent k]
        self.agent_pubs = {kind: [self.create_publisher(t.msg_type, t.full_name(k), t.qos) for k in range(self.N)]
                           for kind, t in topics.AGENT_TOPICS.items() if t.publisher == topics.SIMULATOR}
        self.actions: dict[int, dict[int, int]] = {}  # step -> agent -> action
        self.ready: set[int] = set()
        self.stale = 0
        self.conflicting: dict[int, int] = {}  # agent -> steps with two different actions for it
        action = topics.AGENT_TOPICS["action"]
        for k in range(self.N):
            self.create_subscription(action.msg_type, action.full_name(k),
                                     self.rejections.guard(action.full_name(k), partial(self._on_action, k)),
                                     action.qos)
        self.missing: list[dict] = []  # {"agent", "step"} for actions that did not come in time
        self.interrupted_at: int | None = None  # the step a signal stopped the run at
        self.resent_observations = 0  # observations sent again to an agent that was late (wait_for_actions)
        self.absent: set[int] = set()
        self.announced_absent: set[int] = set()  # the absent set the last status carried
        self.crowded: dict[str, int] = {}  # action topic -> status periods with more than one publisher
        # heartbeat while waiting for actions, on the wall clock (the node's own clock is simulation time)
        self.final_status: dict | None = None  # once the run has ended, the heartbeat repeats its final status
        self.create_timer(0.5, lambda: self.publish_status(**(self.final_status or {"done": False})),
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.trajectory = [self.env.pos[0].copy()]
        self.coverage = [float(self.env.coverage[0])]
        self.step_times: list[float] = []
        self.step_had_absent: list[bool] = []  # an agent was absent (not waited for) at that step
        self.action_counts = np.zeros(3, dtype=np.int64)  # moves, stay, comm (a missing action counts as stay)
        self.radio_pairs: list[tuple[int, int]] | None = None  # the links last put in force
        self.radio_applied = -1  # the last step whose links the radio reported in force
        self.radio_waits: list[float] = []  # seconds waited for each change of the links
        self.radio_late = 0  # changes not reported in force within action_timeout
        self.radio_sock: socket.socket | None = None
        if self.radio:
            try:
                self.radio_sock = socket.socket(fileno=radio_fd)
            except OSError as exc:
                raise ValueError(f"parameter radio_fd {radio_fd}: not a socket of this process ({exc})") from None
            self.radio_reader = radio_channel.LineReader(self.radio_sock)
        self.executor_ = ros.executor_for(self)

    def _wait_radio_applied(self, t: int, timeout: float) -> bool:
        """Read the radio's answers until the links of step t are in force (True), for at most `timeout` seconds,
        handing queued messages to their callbacks meanwhile."""
        assert self.radio_sock is not None
        end = time.monotonic() + timeout
        while self.radio_applied < t and not self.stopper.stopping:
            left = end - time.monotonic()
            if left <= 0:
                return False
            if select.select([self.radio_sock], [], [], min(0.02, left))[0]:
                lines = self.radio_reader.read()
                if lines is None:
                    raise RuntimeError("the radio closed its channel to the simulator")
                for line in lines:
                    self.radio_applied = max(self.radio_applied, radio_channel.parse_applied_line(line))
            else:
                ros.take_all(self.executor_)
        return self.radio_applied >= t

    def sync_radio(self, t: int) -> None:
        """With `radio`: when the direct links of step t differ from those in force, send them to the radio over
        the private channel and wait (up to action_timeout) until it reports them in force. Called once
        every present agent acted at t, so every exchange of t - 1 is over before a link goes away."""
        if not self.radio:
            return
        upper = np.triu(self.env.within[0], 1)
        pairs = [(int(i), int(j)) for i, j in zip(*np.nonzero(upper), strict=True)]
        if pairs == self.radio_pairs:
            return
        self.radio_pairs = pairs
        start = time.monotonic()
        assert self.radio_sock is not None
        self.radio_sock.sendall(radio_channel.links_line(t, pairs))
        if not self._wait_radio_applied(t, self.action_timeout) and not self.stopper.stopping:
            self.radio_late += 1
            self.get_logger().warning(f"the radio did not report the links of step {t} in force within "
                                      f"{self.action_timeout} s; naming partners all the same")
        self.radio_waits.append(time.monotonic() - start)

    def _on_action(self, k: int, msg) -> None:
        step, agent, action = topics.parse_action(msg)
        if agent != k:
            raise ValueError(f"wrong agent id: {agent} on agent {k}'s topic")
        if step == topics.READY_STEP:
            self.ready.add(k)
            return
        if not 0 <= action < NUM_ACTIONS:
            raise ValueError(f"action out of range: {action}")
        t = int(self.env.t[0])
        if k in self.absent and t - BACK_WINDOW <= step <= t:
            # it is back: wait for it again from the next step on. Its action is for a recent step, not only the
            # current one: a team that does not wait for it runs ahead by its round trip, so it may never match t
            self.absent.discard(k)
            self.get_logger().info(f"agent {k} is back at step {t}")
        if step != t:
            self.stale += 1  # an action for another step: too late or from the future
            return
        taken = self.actions.setdefault(step, {})
        if k in taken:  # a second action for one agent and step: someone else speaks for it; the first counts
            if taken[k] != action:
                self.conflicting[k] = self.conflicting.get(k, 0) + 1
            return
        taken[k] = action

    def spin_until(self, cond, timeout_s: float) -> bool:
        return ros.spin_until(self.executor_, cond, timeout_s, stop=lambda: self.stopper.stopping)

    def wait_for_agents(self) -> None:
        extra = self.listeners
        per_agent = [p for pubs in self.agent_pubs.values() for p in pubs]

        def all_ready() -> bool:
            return (len(self.ready) == self.N
                    and all(p.get_subscription_count() >= 1 + extra for p in per_agent)
                    and self.clock_pub.get_subscription_count() >= extra)

        self.spin_until(all_ready, self.startup_timeout)
        if self.stopper.stopping:
            raise KeyboardInterrupt
        if all_ready() and self.crowded_topics():
            # a second publisher on an action topic (a squatter, another run on this domain) cannot hold the run
            # back: it starts, the crowding is counted and the run reported as disturbed
            self.note_crowding()
            return
        if len(self.ready) == self.N and not all_ready():
            raise TimeoutError(f"within {self.startup_timeout:.0f} s: the agents are ready but the {extra} extra "
                               "listener(s) did not match every topic")
        if len(self.ready) < self.N:
            missing = sorted(set(range(self.N)) - self.ready)
            never = [k for k in missing if self.count_publishers(topics.action(k)) == 0]
            waiting = [k for k in missing if k not in never]
            parts = ([f"agents {never} never started (nothing publishes their action topic)"] if never else []) + \
                ([f"agents {waiting} run but did not report ready"] if waiting else [])
            raise TimeoutError(f"within {self.startup_timeout:.0f} s: " + "; ".join(parts))

    def note_crowding(self) -> None:
        """During the run: a second publisher on an agent's action topic is counted and reported once (a
        restarted agent's old endpoint lingers for a while too, so this is a report, not a stop)."""
        for topic in self.crowded_topics():
            if topic not in self.crowded:
                self.get_logger().warning(f"more than one publisher on {topic}: an outsider may be acting for "
                                          "that agent (see docs/reliability.md)")
            self.crowded[topic] = self.crowded.get(topic, 0) + 1

    def crowded_topics(self) -> list[str]:
        """Action topics with more than one publisher: each must be agent k's alone."""
        return [topics.action(k) for k in range(self.N) if self.count_publishers(topics.action(k)) > 1]

    def publish_observations(self, agents: list[int] | None = None) -> None:
        """The observation of the current step to every agent (with the clock), or again to `agents` only."""
        t = int(self.env.t[0])
        stamp = stamp_of(t)
        if agents is None:
            clock = ClockMsg()
            clock.clock = stamp
            self.clock_pub.publish(clock)
        cell = self.cfg.cell_size
        for k in range(self.N) if agents is None else agents:
            pubs = {kind: self.agent_pubs[kind][k] for kind in topics.OBSERVATION}
            pubs["local_map"].publish(grid_to_msg(self.env.maps[0, k, 0], cell, stamp, origin_xy=self.origin))
            pubs["transmission_map"].publish(transmission_to_msg(self.env.maps[0, k, 2], self.env.radio_range(0, k),
                                                                 cell, stamp, origin_xy=self.origin))
            y, x = self.env.pos[0, k]
            pubs["pose"].publish(cell_to_pose(int(y), int(x), cell, stamp, origin_xy=self.origin))

    def wait_for_actions(self, t: int, present: set[int]) -> None:
        """Wait up to `action_timeout` for the present agents' actions for step t. Every OBSERVATION_RESEND_S the
        observation of t goes again to those not heard from: an outsider's flood on a topic can push it out of an
        agent's queue before the agent takes it, and the copy is the same message, so an agent that has it
        already (or acted on it) ignores it."""
        end = time.monotonic() + self.action_timeout
        heard = lambda: present <= set(self.actions.get(t, {}))  # noqa: E731
        while not self.spin_until(heard, max(0.0, min(timing.OBSERVATION_RESEND_S, end - time.monotonic()))):
            if self.stopper.stopping or time.monotonic() >= end:
                return
            late = sorted(present - set(self.actions.get(t, {})))
            self.publish_observations(late)
            self.resent_observations += len(late)

    def publish_partners(self, t: int, acts: np.ndarray, late: list[int]) -> None:
        """To each agent that chose comm at t: the agents within r_c of it at t that chose comm too (the direct
        links of Eq. 1's clusters; the agents relay for the rest). To each agent whose action for t did not come
        in time: none (its action counted as stay), so one that chose comm late does not wait for partners."""
        comm = acts == COMM
        within = self.env.within[0]  # (N, N) direct links at the positions of step t
        for k in map(int, np.flatnonzero(comm)):
            partners = [int(j) for j in np.flatnonzero(comm & within[k]) if j != k]
            self.agent_pubs["comm_partners"][k].publish(topics.partners_msg(t, partners))
        for k in late:
            self.agent_pubs["comm_partners"][k].publish(topics.partners_msg(t, []))

    def publish_status(self, done: bool, **extra) -> None:
        if done:
            self.final_status = {"done": True, **extra}
        self.announced_absent = set(self.absent)
        status = {"step": int(self.env.t[0]), "coverage": float(self.env.coverage[0]), "done": done,
                  "absent": sorted(self.absent), **extra}
        self.status_pub.publish(String(data=json.dumps(status)))

    def run(self) -> dict:
        """The lockstep loop to the end of the run; stopped by a signal, the record of the steps taken so far
        (not a success; `interrupted_at` says where)."""
        result = None
        while result is None:
            if self.stopper.stopping:
                self.interrupted_at = int(self.env.t[0])
                final = self.env.episode_metrics(np.array([0]), np.array([False]))
                return {**map_record(self.case.name, final, 0), "success": False}
            t = int(self.env.t[0])
            start = time.monotonic()
            self.publish_observations()
            present = set(range(self.N)) - self.absent  # an absent agent is not waited for
            self.wait_for_actions(t, present)
            got = self.actions.pop(t, {})
            acts = np.full((1, self.N), STAY, dtype=np.int64)
            late = [k for k in range(self.N) if k not in got]
            for k in range(self.N):
                if k in got:
                    acts[0, k] = got[k]
                else:
                    self.missing.append({"agent": k, "step": t})
                    if k in present:
                        self.absent.add(k)
                        self.get_logger().warning(f"no action from agent {k} for step {t} within "
                                                  f"{self.action_timeout} s: it stays until it answers again")
            self.sync_radio(t)
            self.publish_partners(t, acts[0], late)
            self.action_counts += action_counts(acts)
            _, _, term, trunc, info = self.env.step(acts)
            self.trajectory.append(self.env.pos[0].copy())
            self.coverage.append(float(self.env.coverage[0]))
            self.step_times.append(time.monotonic() - start)
            self.step_had_absent.append(len(present) < self.N)
            if term[0] or trunc[0]:
                final = info.get("final") or self.env.episode_metrics(np.array([0]), term)
                result = {**map_record(self.case.name, final, 0), "success": bool(term[0])}
            elif self.absent != self.announced_absent or int(self.env.t[0]) % STATUS_EVERY == 0:
                if int(self.env.t[0]) % STATUS_EVERY == 0:
                    self.note_crowding()
                self.publish_status(False)  # on a change of who is absent, and every STATUS_EVERY steps
        self.publish_observations()  # the final observations, so agents hold the final maps too
        self.publish_status(True, n_steps=result["n_steps"], success=result["success"])
        return result

    def metrics(self, per_map: dict) -> dict:
        """The evaluation record of `dmarl eval` for this one map, plus what only a deployment has."""
        steps = np.array(self.step_times)
        had_absent = np.array(self.step_had_absent, dtype=bool)

        def rate(mask: np.ndarray) -> float | None:
            return float(mask.sum() / steps[mask].sum()) if mask.any() else None

        shares = action_shares(self.action_counts)
        return {
            **result_record(self.policy_name, self.cfg, [per_map], [self.coverage], shares),
            "deployed": {
                "missing_actions": self.missing,
                "absent_steps": absent_ranges(self.missing),
                "stale_actions": self.stale,
                "resent_observations": self.resent_observations,
                "conflicting_actions": {str(k): n for k, n in sorted(self.conflicting.items())},
                "rejected": self.rejections.as_dict(),
                "parameter_changes": run_time_changes(self),
                "crowded_action_topics": self.crowded,
                "steps_per_s": float(len(steps) / steps.sum()) if steps.size else None,
                "steps_per_s_all_present": rate(~had_absent),
                "steps_per_s_with_absent": rate(had_absent),  # a dead robot must not slow the team
                **({"radio": {"link_changes": len(self.radio_waits), "late": self.radio_late,
                              "wait_ms_mean": round(1e3 * float(np.mean(self.radio_waits)), 2),
                              "wait_ms_max": round(1e3 * float(np.max(self.radio_waits)), 2),
                              "wait_ms_per_step": round(1e3 * float(np.sum(self.radio_waits)) / max(1, len(steps)), 2)}}
                   if self.radio_waits else {}),
            },
            "trajectories_yx": np.stack(self.trajectory, axis=1).tolist(),  # (N, T+1, 2)
            "global_maps": self.env.maps[0, :, 1].tolist(),
            "truth": self.case.grid.tolist(),
        }


def write_picture(path: Path, metrics: dict, cell_size: float, origin: tuple[float, float]) -> None:
    """final.png beside the metrics: the team map with every trajectory, then each agent's own global map,
    titled, with axes in metres and a legend (`render.run_figure`)."""
    from .render import run_figure, save_png

    globals_ = np.array(metrics["global_maps"], dtype=np.int8)
    run = metrics["per_map"][0]
    title = (f"{run['map']}: {metrics['policy']}, {len(globals_)} agents, {run['n_steps']} steps, coverage "
             f"{run['coverage']:.3f}" + (" (interrupted)" if metrics.get("interrupted") else ""))
    save_png(path, run_figure(np.array(metrics["truth"], dtype=np.int8), np.minimum.reduce(list(globals_)),
                              np.array(metrics["trajectories_yx"]), globals_, cell_size, origin, title))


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


def main(args: list[str] | None = None) -> int:
    started = ros.start_node("dmarl_sim", args, SimNode)
    if isinstance(started, int):
        return started
    sim, context, stopper = started
    log = sim.get_logger()
    code = ExitCode.OK
    try:
        sim.wait_for_agents()
        log.info(f"{sim.N} agents ready on {sim.case.name}; running")
        result = sim.run()
        if sim.interrupted_at is not None:  # stopped mid-run: the steps taken so far are still written
            log.info(f"interrupted ({stopper.signal_name or 'stop'}) at step {sim.interrupted_at}")
            sim.publish_status(True, interrupted=True)
            code = ExitCode.INTERRUPTED
        else:
            log.info(f"done: n_steps {result['n_steps']}, success {result['success']}, "
                     f"{len(sim.missing)} missing actions")
        if sim.out:
            metrics = sim.metrics(result)
            if sim.interrupted_at is not None:
                metrics["interrupted"] = {"at_step": sim.interrupted_at, "signal": stopper.signal_name or "stop"}
            picture = lambda path: write_picture(path, metrics, sim.cfg.cell_size, sim.origin)  # noqa: E731
            if not write_run_results(sim.out, metrics, picture, log):
                code = ExitCode.RESULT_NOT_WRITTEN
        sim.spin_until(None, 0.3)  # let the final status reach the agents
    except TimeoutError as exc:
        log.error(str(exc))
        code = ExitCode.STARTUP_TIMEOUT
    except KeyboardInterrupt:
        log.info(f"interrupted ({stopper.signal_name or 'stop'})")
        sim.publish_status(True, interrupted=True)
        code = ExitCode.INTERRUPTED
    return ros.close_and_exit([sim], context, code)


if __name__ == "__main__":
    sys.exit(main())
