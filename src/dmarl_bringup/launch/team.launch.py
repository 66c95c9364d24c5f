"""A D-MARL team: the simulator node and `num_agents` agent nodes (namespaces /agent_0 ...), all reading one params
file (`ros2 launch dmarl_bringup team.launch.py policy:=case5_mates num_agents:=6 map:=/path/map.yaml`); with
`interface:=goal`, one explorer per robot in /robot_0 ... for robots with SLAM and nav2, no simulator
(docs/deployment.md, "On robots"); `interface:=goal world:=realtime` adds the real-time world. `dmarl launch`
starts exactly these nodes with exactly these parameters (dmarl_bringup.team.team_nodes)."""

import os

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch_ros.actions import Node

from dmarl_bringup.team import DEFAULT_POLICY, TeamArguments, team_nodes

PARAMS_FILE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "params", "team.params.yaml")


def team(context):
    arg = context.launch_configurations
    nodes = team_nodes(TeamArguments(policy=arg["policy"], num_agents=int(arg["num_agents"]), map=arg["map"],
                                     params_file=arg["params_file"],
                                     use_sim_time=arg["use_sim_time"].lower() in ("true", "1"),
                                     interface=arg["interface"], world=arg["world"]))
    return [Node(package=n.package, executable=n.executable, name=n.name, namespace=n.namespace,
                 parameters=[n.params_file, n.overrides], output="screen") for n in nodes]


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("policy", default_value=DEFAULT_POLICY,
                              description="a shipped model's name or a model folder"),
        DeclareLaunchArgument("num_agents", default_value="4",
                              description="agent nodes to start (a frontier model runs any team size)"),
        DeclareLaunchArgument("map", default_value="",
                              description="a map_server YAML for the simulator; empty: the params file's test_map"),
        DeclareLaunchArgument("params_file", default_value=os.path.normpath(PARAMS_FILE),
                              description="the team's params file (the world once under /**)"),
        DeclareLaunchArgument("use_sim_time", default_value="true",
                              description="every node on the simulator's /clock"),
        DeclareLaunchArgument("interface", default_value="step",
                              description="step: the simulator and lockstep agents; goal: one explorer per robot "
                                          "in /robot_k (map, pose in; goal_pose out), no simulator"),
        DeclareLaunchArgument("world", default_value="",
                              description="with interface:=goal: empty for real robots, realtime for the real-time "
                                          "world (robots, lidar, SLAM, nav2 and radio stand-ins; map:= its map)"),
        OpaqueFunction(function=team),
    ])
