"""The one launch file and its params file: what `dmarl launch` starts is what the launch file would start."""

import runpy
import sys
import types
from pathlib import Path

import pytest
import yaml

from dmarl_bringup.launch import loopback_plan
from dmarl_bringup.team import PARAMS_FILE, RunSettings, TeamArguments, run_parameters, team_nodes
from dmarl_core.config import EnvConfig
from dmarl_tools.cli import main

ROOT = Path(__file__).resolve().parents[1]
LAUNCH_FILE = ROOT / "src" / "dmarl_bringup" / "launch" / "team.launch.py"


class Recorded:
    """A stand-in for a launch action: keeps what it was constructed with (the `launch` and `launch_ros` packages
    have no wheel here; the launch file's own code runs)."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


@pytest.fixture
def launch_modules(monkeypatch):
    launch, actions, launch_ros, ros_actions = (types.ModuleType(n) for n in
                                                ("launch", "launch.actions", "launch_ros", "launch_ros.actions"))
    launch.LaunchDescription = Recorded
    actions.DeclareLaunchArgument = type("DeclareLaunchArgument", (Recorded,), {})
    actions.OpaqueFunction = type("OpaqueFunction", (Recorded,), {})
    ros_actions.Node = type("Node", (Recorded,), {})
    for name, module in (("launch", launch), ("launch.actions", actions), ("launch_ros", launch_ros),
                         ("launch_ros.actions", ros_actions)):
        monkeypatch.setitem(sys.modules, name, module)


def launched(arguments: dict[str, str]) -> list[Recorded]:
    """The Node actions of the launch file for `arguments` (the rest at their declared defaults)."""
    description = runpy.run_path(str(LAUNCH_FILE))["generate_launch_description"]()
    entities = description.args[0]
    defaults = {e.args[0]: e.kwargs["default_value"] for e in entities if type(e).__name__ == "DeclareLaunchArgument"}
    assert set(defaults) == {"policy", "num_agents", "map", "params_file", "use_sim_time", "interface", "world"}
    opaque = [e for e in entities if type(e).__name__ == "OpaqueFunction"]
    context = types.SimpleNamespace(launch_configurations={**defaults, **arguments})
    return opaque[0].kwargs["function"](context)


def as_arguments(node: Recorded) -> tuple[str, list[str]]:
    """The package and the command-line arguments launch_ros hands a Node: its name and namespace remapped, then
    each entry of `parameters` as a params file (a dict written to one first), in order."""
    kw = node.kwargs
    files, overrides = kw["parameters"]
    args = ["--ros-args", "-r", f"__node:={kw['name']}", "-r", f"__ns:={kw['namespace']}", "--params-file", files]
    for name, value in overrides.items():
        args += ["-p", f"{name}:={yaml.safe_dump(value, default_flow_style=True).strip().removesuffix('...').strip()}"]
    return kw["package"], args


def test_dmarl_launch_starts_the_nodes_and_parameters_of_the_launch_file(launch_modules, tmp_path):
    params = str(tmp_path / "params.yaml")
    arguments = {"policy": "/models/case5_mates", "num_agents": "3", "map": "/maps/depot.yaml",
                 "params_file": params}
    nodes = launched(arguments)
    assert [n.kwargs["namespace"] for n in nodes] == ["/", "/agent_0", "/agent_1", "/agent_2"]
    plan = loopback_plan(team_nodes(TeamArguments(policy="/models/case5_mates", num_agents=3,
                                                  map="/maps/depot.yaml", params_file=params)), tmp_path, {})
    assert list(plan) == ["sim", "agent_0", "agent_1", "agent_2"]
    for node, (command, *_rest) in zip(nodes, plan.values(), strict=True):
        package, args = as_arguments(node)
        assert Path(command[0]).name == package == node.kwargs["executable"]
        assert command[1:] == args
    sim_args = plan["sim"][0]
    assert "map:=/maps/depot.yaml" in sim_args and "num_agents:=3" in sim_args
    assert "policy:=/models/case5_mates" in plan["agent_2"][0] and "agent_id:=2" in plan["agent_2"][0]


def test_the_launch_file_defaults_to_the_shipped_params_file_and_policy(launch_modules):
    nodes = launched({})
    assert len(nodes) == 5 and nodes[1].kwargs["parameters"][0] == str(PARAMS_FILE)
    assert nodes[1].kwargs["parameters"][1]["policy"] == "case5_mates"
    assert "map" not in nodes[0].kwargs["parameters"][1]  # the params file's test map


def test_the_goal_interface_launches_one_explorer_per_robot_with_the_others_as_peers(launch_modules):
    nodes = launched({"interface": "goal", "num_agents": "3", "use_sim_time": "false"})
    assert [n.kwargs["namespace"] for n in nodes] == ["/robot_0", "/robot_1", "/robot_2"]
    own = [n.kwargs["parameters"][1] for n in nodes]
    assert [o["peers"] for o in own] == ["/robot_1,/robot_2", "/robot_0,/robot_2", "/robot_0,/robot_1"]
    assert all(o["interface"] == "goal" and o["use_sim_time"] is False for o in own)
    assert [n.kwargs["parameters"][1] for n in nodes] == [
        s.overrides for s in team_nodes(TeamArguments(num_agents=3, use_sim_time=False, interface="goal"))]
    with pytest.raises(ValueError, match="interface must be one of"):
        TeamArguments(interface="nav2")


def test_the_realtime_world_is_the_launch_files_and_hears_teammates_only_through_its_radio(launch_modules, tmp_path):
    from dmarl_bringup.realtime_launch import _command

    params = str(tmp_path / "params.yaml")
    arguments = {"interface": "goal", "world": "realtime", "num_agents": "3", "map": "/maps/depot.yaml",
                 "params_file": params, "policy": "frontier"}
    nodes = launched(arguments)
    assert [n.kwargs["namespace"] for n in nodes] == ["/", "/robot_0", "/robot_1", "/robot_2"]
    world = nodes[0].kwargs
    assert (world["package"], world["executable"], world["name"]) == ("dmarl_sim", "dmarl_realtime", "dmarl_realtime")
    assert world["parameters"][1]["use_sim_time"] is False  # the world keeps the clock; the agents follow it
    assert [n.kwargs["parameters"][1]["peers"] for n in nodes[1:]] == [
        "/radio/robot_0/robot_1,/radio/robot_0/robot_2", "/radio/robot_1/robot_0,/radio/robot_1/robot_2",
        "/radio/robot_2/robot_0,/radio/robot_2/robot_1"]
    specs = team_nodes(TeamArguments(policy="frontier", num_agents=3, map="/maps/depot.yaml", params_file=params,
                                     interface="goal", world="realtime"))
    for node, spec in zip(nodes, specs, strict=True):  # what `dmarl launch --realtime` starts
        package, args = as_arguments(node)
        command = _command(spec)
        assert Path(command[0]).name == node.kwargs["executable"] and command[1:] == args
    with pytest.raises(ValueError, match="a world for the goal interface"):
        TeamArguments(world="realtime")


def test_the_shipped_params_file_is_what_params_file_writes_with_the_world_once(tmp_path):
    assert main(["params-file", "--out", str(tmp_path / "team.params.yaml")]) == 0
    assert (tmp_path / "team.params.yaml").read_text() == PARAMS_FILE.read_text(), "stale: `dmarl params-file`"
    doc = yaml.safe_load(PARAMS_FILE.read_text())
    assert list(doc) == ["/**", "/dmarl_sim"]
    assert doc["/**"]["ros__parameters"]["grid_size"] == 50 and "grid_size" not in doc["/dmarl_sim"]["ros__parameters"]
    assert main(["params-file", "--policy", "case1", "--out", str(tmp_path / "case1.yaml")]) == 0
    assert yaml.safe_load((tmp_path / "case1.yaml").read_text())["/**"]["ros__parameters"]["reward_case"] == 1


def test_a_run_gives_each_agent_only_its_result_file_of_its_own():
    settings = RunSettings(sim_out="/o/metrics.json", agent_outs={0: "/o/agent_0.json", 1: "/o/agent_1.json"})
    run = run_parameters(EnvConfig(num_agents=2), {"map_seed": 3}, settings)
    doc = yaml.safe_load(run.as_yaml())
    assert doc["/agent_1/agent"] == {"ros__parameters": {"out": "/o/agent_1.json"}}
    assert doc["/dmarl_sim"]["ros__parameters"]["map_seed"] == 3
    spec = team_nodes(TeamArguments(num_agents=2))[2]
    own = run.of_node(spec)
    assert own["out"] == "/o/agent_1.json" and own["agent_id"] == 1 and own["comm_range"] == 5.0
    with pytest.raises(ValueError, match="num_agents must be >= 1"):
        TeamArguments(num_agents=0)
