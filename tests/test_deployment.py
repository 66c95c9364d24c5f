"""The deployed system: simulator process + one process per agent over loopback DDS."""

import json
from pathlib import Path

import numpy as np
import pytest
from dds_domains import fresh_domain

from dmarl_agent.agent_node import AgentBrain, AgentNode
from dmarl_agent.launch import launch
from dmarl_agent.policy import load_policy
from dmarl_sim.evaluation import evaluate
from dmarl_sim.testmaps import load_testset

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "case4"
HORIZON = 80


@pytest.fixture(scope="module")
def deployed(tmp_path_factory):
    out = tmp_path_factory.mktemp("launch")
    metrics = launch(MODEL, out / "run", test_map=0, record=out / "run.mcap", domain=fresh_domain(),
                     horizon=HORIZON, progress=False, exchange_timeout=3.0)  # no faults here: never time out
    return out, metrics


def test_deployed_run_reproduces_the_in_process_env_step_for_step(deployed):
    out, metrics = deployed
    policy = load_policy(MODEL)
    cfg = policy.cfg
    ref = evaluate(policy, cfg.replace(horizon=HORIZON), load_testset(limit=1))
    np.testing.assert_array_equal(np.array(metrics["trajectories_yx"]), ref["_recorded"]["trajectories"])
    assert metrics["per_map"][0] == ref["per_map"][0]  # n_steps, coverage, Jaccard, IG, collisions
    assert metrics["deployed"]["missing_actions"] == [] and metrics["launch"]["died"] == {}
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

    out, metrics = deployed
    seen: dict[str, int] = {}
    with open(out / "run.mcap", "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        for schema, channel, _message, msg in reader.iter_decoded_messages():
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            if schema.name == "nav_msgs/msg/OccupancyGrid":
                assert len(msg.data) == msg.info.width * msg.info.height
    expected = {"/map", "/exploration_status"} | {f"/agent_{k}/{t}" for k in range(4)
                                                  for t in ("local_map", "transmission_map", "pose", "action")}
    assert expected <= set(seen)
    assert any(t.endswith("/global_map") for t in seen)
    assert seen["/agent_0/pose"] >= HORIZON
    assert sum(seen.values()) == metrics["launch"]["recorded_messages"]


def test_a_map_from_an_agent_out_of_range_never_enters(tmp_path):
    brain = AgentBrain(load_policy(MODEL), agent_id=0)
    node = AgentNode(brain, num_agents=4, exchange_timeout=0.2, domain_id=fresh_domain(), sim_timeout=1)
    unknown = np.full((50, 50), 2, dtype=np.int8)
    local = unknown.copy()
    local[10:15, 10:15] = 0
    trans = np.zeros((50, 50), dtype=np.int8)
    trans[12, 12] = trans[12, 18] = 1  # itself and agent 1 (6 cells away) are in range
    brain.observe(local, trans, (12, 12))
    t = node.step = 7
    node.poses[t] = {0: (12, 12), 1: (12, 18), 2: (40, 40), 3: (2, 45)}  # agents 2 and 3 are far away
    node.peer_actions[t] = {1: 9, 2: 9, 3: 8}
    near_map = unknown.copy()
    near_map[10:15, 16:21] = 0
    far_map = np.zeros((50, 50), dtype=np.int8)  # claims the whole map is known free
    for rnd in range(3):
        node.inbox[(t, rnd)] = {1: near_map, 2: far_map}
    node.exchange(t)
    g = brain.global_map
    assert (g[10:15, 16:21] == 0).all()  # agent 1's map entered
    assert (g[40:45, 40:45] == 2).all() and (g == 2).sum() == 2500 - 25 - 25  # agent 2's never did
    assert node.exchanges["out_of_range"] == 3 and node.exchanges["received"] == 3
    node.node.close()
