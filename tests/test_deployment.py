"""The deployed system: simulator process + one process per agent over loopback DDS."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from ros_agents import agent_node, close
from ros_domains import fresh_domain

from dmarl_agent.policy import load_policy
from dmarl_bringup.launch import LaunchRequest, launch
from dmarl_msgs_py import ros
from dmarl_sim.evaluation import evaluate
from dmarl_sim.testmaps import load_testset

pytestmark = pytest.mark.ros  # real DDS processes (or a colcon build): `pytest -m "not ros"` skips them

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "case4"
HORIZON = 200


REAL_MAPS = Path(__file__).with_name("data") / "real_maps"
NODES = ["/dmarl_sim"] + [f"/agent_{k}/agent" for k in range(4)]
WATCHED = ["/agent_0/local_map", "/agent_0/pose", "/clock", "/map", "/rosout"]


@pytest.fixture(scope="module")
def deployed(tmp_path_factory):
    out = tmp_path_factory.mktemp("launch")
    domain = fresh_domain()
    observer = subprocess.Popen(  # an independent rclpy process, started before the launch
        [sys.executable, str(Path(__file__).with_name("ros_peer.py")), "observe", ",".join(NODES), ",".join(WATCHED),
         "60"], env=ros.loopback_environment(domain=domain), stdout=subprocess.PIPE, text=True)
    # no faults here: never time out
    metrics = launch(LaunchRequest(MODEL, out / "run", test_map=0, record=out / "bag", domain=domain,
                                   horizon=HORIZON, progress=False, exchange_timeout=3.0))
    seen = json.loads(observer.communicate(timeout=90)[0].strip().splitlines()[-1])
    return out, metrics, seen


def test_an_outside_rclpy_process_sees_the_nodes_their_parameters_and_topics(deployed):
    _, _, seen = deployed
    assert set(NODES) <= set(seen["nodes"]), seen["nodes"]
    sim = seen["parameters"]["/dmarl_sim"]
    assert {"reward_case", "comm_range", "rewards.r_col", "test_map", "action_timeout", "use_sim_time"} <= set(sim)
    for k in range(4):
        assert {"agent_id", "policy", "drop_rate", "exchange_timeout", "num_agents"} <= set(
            seen["parameters"][f"/agent_{k}/agent"])
    assert all(seen["received"][t] > 0 for t in WATCHED), seen["received"]


def test_deployed_run_reproduces_the_in_process_env_step_for_step(deployed):
    out, metrics, _ = deployed
    policy = load_policy(MODEL)
    cfg = policy.cfg
    ref = evaluate(policy, cfg.replace(horizon=HORIZON), load_testset(limit=1))
    np.testing.assert_array_equal(np.array(metrics["trajectories_yx"]), ref["_recorded"]["trajectories"])
    assert metrics["per_map"][0] == ref["per_map"][0]  # n_steps, coverage, Jaccard, IG, collisions
    assert metrics["deployed"]["missing_actions"] == [] and metrics["launch"]["died"] == {}
    assert metrics["disturbed"] == {}  # nothing rejected, late, absent, crowded or dead: a clean run
    assert metrics["exchanges"]["timeouts"] == 0
    sim_globals = np.array(metrics["global_maps"])
    np.testing.assert_array_equal(sim_globals, ref["_recorded"]["global_maps"])
    exchanged = 0
    for k in range(cfg.num_agents):
        agent = json.loads((out / "run" / f"agent_{k}.json").read_text())
        # each agent's own global map, built from what it sensed and received, equals the env's (Eq. 1)
        np.testing.assert_array_equal(np.array(agent["global_map"]), sim_globals[k])
        exchanged += agent["exchanges"]["received"]
    assert exchanged > 0, "no map exchange happened: the test did not exercise communication"
    assert (out / "run" / "final.png").read_bytes()[:4] == b"\x89PNG"


def test_recording_decodes_with_mcap_ros2(deployed):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out, metrics, _ = deployed
    seen: dict[str, int] = {}
    metadata: dict[str, dict] = {}
    with open(out / "bag" / "bag_0.mcap", "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        for schema, channel, _message, msg in reader.iter_decoded_messages():
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
            metadata[channel.topic] = dict(channel.metadata)
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            if schema.name == "nav_msgs/msg/OccupancyGrid":
                assert len(msg.data) == msg.info.width * msg.info.height
            if channel.topic.endswith("/transmission_map"):  # agents 100, no agent within r_c 0, beyond r_c -1
                values = set(np.unique(np.asarray(msg.data)).tolist())
                assert values == {-1, 0, 100} or values == {-1, 100}, values
    expected = {"/map", "/exploration_status", "/clock"} | {f"/agent_{k}/{t}" for k in range(4)
                                                  for t in ("local_map", "transmission_map", "pose", "action")}
    assert expected <= set(seen)
    assert any(t.endswith("/global_map") for t in seen)
    assert seen["/agent_0/pose"] >= HORIZON
    assert sum(seen.values()) == metrics["launch"]["recorded_messages"]
    # rosbag2's metadata: the offered QoS (a replayed /map is latched again) and the Jazzy type hash
    assert "durability: 1" in metadata["/map"]["offered_qos_profiles"]  # transient local
    assert "durability: 2" in metadata["/agent_0/pose"]["offered_qos_profiles"]  # volatile
    assert metadata["/map"]["topic_type_hash"] == (
        "RIHS01_8d348150c12913a31ee0ec170fbf25089e4745d17035792a1ba94d6f0bc0cfc7")  # ../shared/ros2-wire.md
    assert metadata["/agent_0/pose"]["topic_type_hash"] == (
        "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8")


def test_the_recording_is_a_rosbag2_bag_folder_with_the_logs(deployed):
    """`--record BAG` writes what `ros2 bag record -s mcap -o BAG` would: metadata.yaml (version 9: topics, types,
    QoS, counts, duration) beside BAG_0.mcap, which holds the same text as its `rosbag2` record; rosbags' Reader
    opens the folder, and /rosout carries the nodes' log lines."""
    import yaml
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    out, metrics, _ = deployed
    info = yaml.safe_load((out / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["bag_0.mcap"]
    with open(out / "bag" / "bag_0.mcap", "rb") as fh:
        reader = make_reader(fh)
        records = {m.name: m.metadata for m in reader.iter_metadata()}
        counts = reader.get_summary().statistics.channel_message_counts
    assert yaml.safe_load(records["rosbag2"]["serialized_metadata"]) == info
    assert info["message_count"] == sum(counts.values()) == metrics["launch"]["recorded_messages"]
    typestore = get_typestore(Stores.ROS2_JAZZY)
    logs = []
    with Reader(out / "bag") as bag:
        assert bag.message_count == info["message_count"] and bag.duration > 0
        assert bag.topics["/map"].msgtype == "nav_msgs/msg/OccupancyGrid"
        by_topic = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
        assert by_topic["/map"]["topic_metadata"]["offered_qos_profiles"][0]["durability"] == "transient_local"
        rosout = [c for c in bag.connections if c.topic == "/rosout"]
        for connection, _t, raw in bag.messages(connections=rosout):
            logs.append(typestore.deserialize_cdr(raw, connection.msgtype))
    assert any(log.name == "dmarl_sim" and "agents ready" in log.msg for log in logs), [log.msg for log in logs][:5]


def test_a_map_from_an_agent_out_of_range_never_enters(tmp_path):
    node = agent_node(0, exchange_timeout=0.2, sim_timeout=1.0)
    brain = node.brain
    unknown = np.full((50, 50), 2, dtype=np.int8)
    local = unknown.copy()
    local[10:15, 10:15] = 0
    trans = np.zeros((50, 50), dtype=np.int8)
    trans[12, 12] = trans[12, 18] = 1  # itself and agent 1 (6 cells away) are in range
    brain.observe(local, trans, (12, 12))
    t = node.step = 7
    node.partners[t] = [1]  # the simulator named agent 1 (in range, chose comm); agent 2 is far away
    near_map = unknown.copy()
    near_map[10:15, 16:21] = 0
    far_map = np.zeros((50, 50), dtype=np.int8)  # claims the whole map is known free
    for rnd in range(3):
        node.inbox[(t, rnd)] = {1: (near_map, False), 2: (far_map, False)}  # (map, lost)
    node.exchange(t)
    g = brain.global_map
    assert (g[10:15, 16:21] == 0).all()  # agent 1's map entered
    assert (g[40:45, 40:45] == 2).all() and (g == 2).sum() == 2500 - 25 - 25  # agent 2's never did
    assert node.exchanges["out_of_range"] == 3 and node.exchanges["received"] == 3
    close(node)


FRONTIER_MODEL = ROOT / "models" / "case5_mates"  # the main job's model: held targets, ghosts, ties, mate windows


def test_a_frontier_model_deploys_in_another_world_and_equals_eval(tmp_path):
    """One shared checkpoint in a world it was not trained in: three agents (it was trained on mixed teams), r_c
    2.5 m instead of 5 m, a generated map of the rooms family (`dmarl launch --agents 3 --comm-range 2.5 --family
    rooms --map-seed 7`): the deployed run equals `dmarl eval` in that world."""
    from dmarl_sim.testmaps import generated_case

    horizon, map_seed = 150, 7
    metrics = launch(LaunchRequest(FRONTIER_MODEL, tmp_path / "run", agents=3, map_seed=map_seed, domain=fresh_domain(),
                                   horizon=horizon, progress=False, exchange_timeout=3.0, comm_range=2.5,
                                   family="rooms"))
    world = load_policy(FRONTIER_MODEL).cfg.replace(num_agents=3, comm_range=2.5, map_family="rooms")
    policy = load_policy(FRONTIER_MODEL, world)
    shared = yaml.safe_load((tmp_path / "run" / "params.yaml").read_text())["/**"]["ros__parameters"]
    assert (shared["comm_range"], shared["map_family"], shared["num_agents"]) == (2.5, "rooms", 3)  # every node's
    cfg = policy.cfg.replace(horizon=horizon)
    case = generated_case(np.random.default_rng(map_seed), cfg, f"seed_{map_seed}")
    ref = evaluate(policy, cfg, [case])
    assert len(metrics["trajectories_yx"]) == 3
    np.testing.assert_array_equal(np.array(metrics["trajectories_yx"]), ref["_recorded"]["trajectories"])
    assert metrics["per_map"][0] == ref["per_map"][0]
    assert metrics["deployed"]["missing_actions"] == [] and metrics["launch"]["died"] == {}
    assert metrics["disturbed"] == {}  # nothing rejected, late, absent, crowded or dead: a clean run


def test_a_real_map_server_map_deploys_and_equals_eval(tmp_path):
    """nav2's depot map (0.05 m pixels, 604 x 307): `dmarl launch --map` resamples it to the policy's cells as
    `dmarl eval --maps-dir` does, and the deployed run is the evaluation, step for step, on a world that is not
    50 x 50 (61 x 31 cells)."""
    from dmarl_sim.testmaps import load_map_dir

    depot = tmp_path / "maps"
    depot.mkdir()
    for suffix in (".yaml", ".pgm"):
        shutil.copy(REAL_MAPS / f"depot{suffix}", depot / f"depot{suffix}")
    metrics = launch(LaunchRequest(FRONTIER_MODEL, tmp_path / "run", map_file=depot / "depot.yaml",
                                   domain=fresh_domain(),
                                   horizon=300, progress=False, exchange_timeout=3.0))
    policy = load_policy(FRONTIER_MODEL)
    cfg = policy.cfg.replace(horizon=300)
    ref = evaluate(policy, cfg, load_map_dir(depot, cfg.num_agents, cfg))
    assert np.array(metrics["truth"]).shape == (31, 61)
    np.testing.assert_array_equal(np.array(metrics["trajectories_yx"]), ref["_recorded"]["trajectories"])
    assert metrics["per_map"][0] == ref["per_map"][0] and metrics["per_map"][0]["success"]
    assert metrics["disturbed"] == {}
