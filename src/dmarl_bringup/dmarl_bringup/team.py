"""The nodes of one team and their parameters, as the launch file (launch/team.launch.py) and `dmarl launch` both
start them: one simulator node `/dmarl_sim` and `num_agents` agent nodes `/agent_k/agent`, each given the params
file and then a few overrides of its own (the policy, its index, the map, the team size, use_sim_time).

A params file holds the world once under `/**` (every node reads it), the simulator's own settings under
`/dmarl_sim`, and, for a run of `dmarl launch`, each agent's result file under `/agent_k/agent`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from dmarl_core.config import EVAL_HORIZON, EnvConfig, config_leaves
from dmarl_msgs_py import timing, topics

SIM_NODE = "/dmarl_sim"
REALTIME_NODE = "/dmarl_realtime"
WORLDS = ("", "realtime")  # on the goal interface: no world (the robots' own), or the real-time world
PARAMS_FILE = Path(__file__).resolve().parents[1] / "params" / "team.params.yaml"  # the shipped one (source tree)
DEFAULT_POLICY = "case5_mates"


@dataclass(frozen=True)
class TeamArguments:
    """The launch file's arguments (`ros2 launch dmarl_bringup team.launch.py name:=value`)."""

    policy: str = DEFAULT_POLICY  # a shipped model's name or a model folder
    num_agents: int = 4  # agent nodes to start (a frontier model runs any team size; a primitive one its own)
    map: str = ""  # a map_server YAML for the simulator; empty: the params file's test_map / map_seed
    params_file: str = str(PARAMS_FILE)
    use_sim_time: bool = True
    interface: str = "step"  # step: the simulator and lockstep agents; goal: robots' explorers, no simulator
    world: str = ""  # on the goal interface: "realtime" adds the real-time world, which is also the radio

    def __post_init__(self) -> None:
        if self.world not in WORLDS:
            raise ValueError(f"world must be one of {WORLDS}, got {self.world!r}")
        if self.world and self.interface != "goal":
            raise ValueError("world:=realtime is a world for the goal interface (interface:=goal)")
        if self.interface not in topics.AGENT_INTERFACES:
            raise ValueError(f"interface must be one of {topics.AGENT_INTERFACES}, got {self.interface!r}")
        if self.num_agents < 1:
            raise ValueError(f"num_agents must be >= 1, got {self.num_agents}")
        if not self.policy:
            raise ValueError("policy is required (a shipped model's name or a model folder)")


@dataclass(frozen=True)
class NodeSpec:
    """One node as launch_ros's Node action takes it: package, executable, name, namespace, parameters (the params
    file, then the overrides)."""

    package: str
    executable: str
    name: str
    namespace: str
    params_file: str
    overrides: dict[str, Any] = field(default_factory=dict)

    @property
    def full_name(self) -> str:
        return f"{self.namespace.rstrip('/')}/{self.name}"

    def ros_args(self) -> list[str]:
        """The node's command-line arguments, as `ros2 run` or a launch file hand them over."""
        args = ["--ros-args", "-r", f"__node:={self.name}", "-r", f"__ns:={self.namespace}",
                "--params-file", self.params_file]
        for name, value in self.overrides.items():  # later rules win over the params file
            args += ["-p", parameter_rule(name, value)]
        return args


def parameter_rule(name: str, value: Any) -> str:
    """`name:=value` with the value written as YAML, as ROS reads it (a string that reads as a number is quoted)."""
    text = yaml.safe_dump(value, default_flow_style=True).strip()
    return f"{name}:={text.removesuffix(chr(10) + '...').strip()}"


def team_nodes(team: TeamArguments) -> list[NodeSpec]:
    """The simulator and the agent nodes of a team; on the goal interface, one explorer per robot in
    /robot_k (no simulator: the robots' SLAM, localisation and nav2, or `dmarl launch --realtime`'s world), each
    with the others as its peers."""
    if team.interface == "goal":
        n = team.num_agents
        # a teammate is heard in its own namespace, or, in the real-time world, where that world's radio relays it
        hear = topics.radio_ns if team.world == "realtime" else lambda _k, j: topics.robot_ns(j)
        agents = [NodeSpec("dmarl_agent", "dmarl_agent", "agent", topics.robot_ns(k), team.params_file,
                           {"use_sim_time": team.use_sim_time, "interface": "goal", "agent_id": k,
                            "policy": team.policy, "peers": ",".join(hear(k, j) for j in range(n) if j != k)})
                  for k in range(n)]
        if team.world != "realtime":
            return agents
        world = NodeSpec("dmarl_sim", "dmarl_realtime", REALTIME_NODE.lstrip("/"), "/", team.params_file,
                         {"use_sim_time": False, "num_agents": n, "policy_name": Path(team.policy).name,
                          **({"map": team.map} if team.map else {})})  # the world keeps the clock
        return [world, *agents]
    common = {"use_sim_time": team.use_sim_time, "num_agents": team.num_agents}
    sim = NodeSpec("dmarl_sim", "dmarl_sim", "dmarl_sim", "/", team.params_file,
                   {**common, "policy_name": Path(team.policy).name, **({"map": team.map} if team.map else {})})
    agents = [NodeSpec("dmarl_agent", "dmarl_agent", "agent", topics.agent_ns(k), team.params_file,
                       {**common, "agent_id": k, "policy": team.policy}) for k in range(team.num_agents)]
    return [sim, *agents]


def world_parameters(cfg: EnvConfig) -> dict[str, Any]:
    """{dotted parameter name: value} of a world config, as the nodes declare them (`params.declare_config`)."""
    return {".".join(path): value for path, _kind, value, _help in config_leaves(EnvConfig, cfg)}


@dataclass(frozen=True)
class RunParameters:
    """What a params file says: `shared` (every node, the world among it), `sim` (the simulator's own) and
    `agents` ({k: agent k's own}, only where a run gives an agent something of its own)."""

    shared: dict[str, Any]
    sim: dict[str, Any]
    agents: dict[int, dict[str, Any]] = field(default_factory=dict)

    def as_yaml(self, header: str = "") -> str:
        doc = {"/**": {"ros__parameters": nest(self.shared)}, SIM_NODE: {"ros__parameters": nest(self.sim)}}
        for k, own in sorted(self.agents.items()):
            doc[f"{topics.agent_ns(k)}/agent"] = {"ros__parameters": nest(own)}
        return header + yaml.safe_dump(doc, sort_keys=False)

    def of_node(self, spec: NodeSpec) -> dict[str, Any]:
        """Every parameter one node gets: the shared ones, its section, its overrides (a host's own file)."""
        own = self.sim if spec.full_name == SIM_NODE else self.agents.get(int(spec.overrides["agent_id"]), {})
        return {**self.shared, **own, **spec.overrides}


@dataclass(frozen=True)
class RunSettings:
    """A run's settings beside its world and map, as the nodes' parameters carry them."""

    seed: int = 0  # the agents' sampling seed and the start cells on a map file
    listeners: int = 0  # subscribers beyond the team (a recorder) every topic must reach before the start
    action_timeout: float = timing.ACTION_TIMEOUT_S
    exchange_timeout: float = timing.EXCHANGE_TIMEOUT_S
    drop_rate: float = 0.0  # a lossy radio's share of lost maps
    sim_out: str = ""  # the simulator's metrics JSON
    agent_outs: dict[int, str] = field(default_factory=dict)  # agent k's result JSON
    radio: bool = False  # on hosts whose network enforces the range: the simulator waits for it, a robot survives
    # dropouts


def run_parameters(world: EnvConfig, where: dict[str, Any], settings: RunSettings = RunSettings()) -> RunParameters:
    """The parameters of a run in `world`: `where` is the simulator's map choice ({"test_map": i}, {"map_seed": s}
    or {"map": file})."""
    s = settings
    shared = {"use_sim_time": True, **world_parameters(world), "seed": s.seed, "listeners": s.listeners,
              "exchange_timeout": s.exchange_timeout, "drop_rate": s.drop_rate,
              **({"sim_timeout": timing.RADIO_SIM_TIMEOUT_S} if s.radio else {})}
    sim = {**where, "action_timeout": s.action_timeout, **({"out": s.sim_out} if s.sim_out else {}),
           **({"radio": True} if s.radio else {})}
    return RunParameters(shared, sim, {k: {"out": path} for k, path in s.agent_outs.items()})


def shipped_parameters() -> RunParameters:
    """The shipped params file's content: the paper's world over the evaluation horizon on test map 0, the
    metrics written to dmarl_run/metrics.json in the folder the simulator runs in."""
    world = EnvConfig(horizon=EVAL_HORIZON)
    return run_parameters(world, {"test_map": 0}, RunSettings(sim_out="dmarl_run/metrics.json"))


SHIPPED_HEADER = ("# The team's parameters for launch/team.launch.py (params_file:=...), written by\n"
                  "# `dmarl params-file`; `dmarl params-file --policy NAME` writes one for a model's own world.\n")


def nest(params: dict[str, Any]) -> dict[str, Any]:
    """Dotted parameter names as nested keys, as a ROS 2 params file writes them."""
    out: dict[str, Any] = {}
    for name, value in params.items():
        *parents, leaf = name.split(".")
        cur = out
        for part in parents:
            cur = cur.setdefault(part, {})
        cur[leaf] = value
    return out
