"""Property-based fuzzing of the decoders and of every handler an agent subscribes with."""

from pathlib import Path

import numpy as np
import pytest
from dds_domains import fresh_domain
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dmarl_agent.agent_node import AgentBrain, AgentNode
from dmarl_agent.policy import load_policy
from dmarl_msgs_py.codec import DecodeError
from dmarl_msgs_py.grid import GridError, cell_to_pose, grid_from_msg, grid_to_msg, stamp_of
from dmarl_msgs_py.msg import AgentAction, Header, OccupancyGrid, String, Time

MODEL = Path(__file__).resolve().parents[1] / "models" / "case4"


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_occupancy_grid_decoder_raises_only_decode_errors(raw):
    try:
        msg = OccupancyGrid.deserialize(b"\x00\x01\x00\x00" + raw)
    except DecodeError:
        return
    assert isinstance(msg.data, np.ndarray) and msg.data.dtype == np.int8


@settings(max_examples=300, deadline=None)
@given(width=st.integers(0, 60), height=st.integers(0, 60), cells=st.binary(max_size=4000),
       res=st.floats(allow_nan=True, allow_infinity=True))
def test_grid_from_msg_returns_a_valid_grid_or_names_the_problem(width, height, cells, res):
    msg = grid_to_msg(np.zeros((1, 1), dtype=np.int8))
    msg.info.width, msg.info.height, msg.info.resolution = width, height, res
    msg.data = np.frombuffer(cells, dtype=np.int8).copy()
    try:
        grid = grid_from_msg(msg)
    except GridError:
        return
    assert grid.shape == (height, width) and set(np.unique(grid)) <= {0, 1, 2}


@pytest.fixture(scope="module")
def agent():
    brain = AgentBrain(load_policy(MODEL), agent_id=0)
    node = AgentNode(brain, num_agents=4, exchange_timeout=0.1, domain_id=fresh_domain(), sim_timeout=1)
    yield node
    node.node.close()


def grids():
    return st.builds(
        lambda w, h, fill, step, rnd: _grid(w, h, fill, step, rnd),
        st.integers(0, 55), st.integers(0, 55), st.integers(-128, 127), st.integers(0, 5000), st.integers(0, 5),
    )


def _grid(w, h, fill, step, rnd):
    msg = grid_to_msg(np.zeros((1, 1), dtype=np.int8), stamp=stamp_of(step))
    msg.info.width, msg.info.height = w, h
    msg.info.map_load_time = Time(rnd, 0)
    msg.data = np.full(50 * 50, fill, dtype=np.int8)
    return msg


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(msgs=st.lists(st.one_of(
    grids(),
    st.builds(lambda y, x, s: cell_to_pose(y, x, 0.5, stamp_of(s)), st.integers(-5, 60), st.integers(-5, 60),
              st.integers(0, 100)),
    st.builds(lambda s, a, k: AgentAction(Header(stamp_of(s), "map"), s, k, a), st.integers(0, 2**32 - 1),
              st.integers(0, 255), st.integers(0, 255)),
    st.builds(String, st.text(max_size=40)),
), max_size=8), raw=st.binary(max_size=64))
def test_no_message_on_any_topic_crashes_an_agent_or_corrupts_its_map(agent, msgs, raw):
    for sub in agent.node.subscriptions:
        sub.handle(b"\x00\x01\x00\x00" + raw)
        for msg in msgs:
            if isinstance(msg, sub.msg_type):
                sub.handle(msg.serialize())
    handler_errors = [kind for (_, kind) in agent.node.rejected if kind.startswith("handler error")]
    assert handler_errors == [], "a handler raised: bad input must be rejected by validation, not by accident"
    g = agent.brain.global_map
    assert g is None or (set(np.unique(g)) <= {0, 1, 2} and g.shape == (50, 50))
    for obs in agent.obs.values():
        for kind in ("local", "trans"):
            if kind in obs:
                assert obs[kind].shape == (50, 50)
