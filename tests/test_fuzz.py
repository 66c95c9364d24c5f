"""Property-based fuzzing of the grid decoder and of every subscription callback of a real agent node."""

from array import array

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from nav_msgs.msg import OccupancyGrid
from ros_agents import agent_node, close, deliver
from std_msgs.msg import Int32MultiArray, String

from dmarl_msgs_py import topics
from dmarl_msgs_py.grid import GridError, cell_to_pose, grid_from_msg, grid_to_msg, stamp_of


@settings(max_examples=300, deadline=None)
@given(width=st.integers(0, 60), height=st.integers(0, 60), cells=st.binary(max_size=4000),
       res=st.floats(allow_nan=True, allow_infinity=True))
def test_grid_from_msg_returns_a_valid_grid_or_names_the_problem(width, height, cells, res):
    msg = grid_to_msg(np.zeros((1, 1), dtype=np.int8))
    msg.info.width, msg.info.height, msg.info.resolution = width, height, res
    msg.data = array("b", cells)
    try:
        grid = grid_from_msg(msg)
    except GridError:
        return
    assert grid.shape == (height, width) and set(np.unique(grid)) <= {0, 1, 2}


@pytest.fixture(scope="module")
def agent():
    node = agent_node(0, exchange_timeout=0.1, sim_timeout=1.0)
    yield node
    close(node)


def _grid(w, h, fill, step, rnd):
    msg = grid_to_msg(np.zeros((1, 1), dtype=np.int8), stamp=stamp_of(step, rnd))
    msg.info.width, msg.info.height = w, h
    msg.data = array("b", np.full(50 * 50, fill, dtype=np.int8).tobytes())
    return msg


def _action(values, labels):
    msg = topics.action_msg(0, 0, 0)
    msg.data = values
    for dim, label in zip(msg.layout.dim, labels):
        dim.label = label
    return msg


MESSAGES = st.lists(st.one_of(
    st.builds(_grid, st.integers(0, 55), st.integers(0, 55), st.integers(-128, 127), st.integers(0, 5000),
              st.integers(0, 5)),
    st.builds(lambda y, x, s: cell_to_pose(y, x, 0.5, stamp_of(s)), st.integers(-5, 60), st.integers(-5, 60),
              st.integers(0, 100)),
    st.builds(lambda s, k, a: topics.action_msg(s, k, a), st.integers(-2, 2**31 - 1), st.integers(-3, 9),
              st.integers(-3, 300)),
    st.builds(_action, st.lists(st.integers(-2**31, 2**31 - 1), max_size=5),
              st.lists(st.sampled_from(["step", "agent", "action", "x"]), max_size=4)),
    st.builds(lambda text: String(data=text), st.text(max_size=40)),
    st.builds(lambda step, done: String(data=f'{{"step": {step}, "done": {done}}}'),
              st.sampled_from(["0", "50.0", "-1", "1e9", "null", '"x"']), st.sampled_from(["true", "false", "1"])),
), max_size=8)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(msgs=MESSAGES)
@pytest.mark.ros
def test_no_message_on_any_topic_crashes_an_agent_or_corrupts_its_map(agent, msgs):
    types = {OccupancyGrid: OccupancyGrid, PoseStamped: PoseStamped, Int32MultiArray: Int32MultiArray,
             String: String}
    for sub in agent.subscriptions:
        for msg in msgs:
            if isinstance(msg, types[sub.msg_type]):
                deliver(sub, msg)
    handler_errors = [kind for (_, kind) in agent.rejections.counts if kind.startswith("handler error")]
    assert handler_errors == [], "a handler raised: bad input must be rejected by validation, not by accident"
    assert agent.world == (50, 50)
    g = agent.brain.global_map
    assert g is None or (set(np.unique(g)) <= {0, 1, 2} and g.shape == (50, 50))
    for obs in agent.obs.values():
        for kind in ("local_map", "transmission_map"):
            if kind in obs:
                assert obs[kind].shape == (50, 50)
        if "pose" in obs:
            assert 0 <= obs["pose"][0] < 50 and 0 <= obs["pose"][1] < 50
    assert all(t <= max(agent.step, agent.sim_step) + 2 for t in agent.obs)  # nothing far in the future


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(body=st.binary(max_size=3000), exact=st.booleans(), little=st.booleans(), step=st.integers(0, 4))
@pytest.mark.ros
def test_arbitrary_bytes_on_the_raw_subscriptions_are_rejected_or_decoded(agent, body, exact, little, step):
    """The maps and statuses are taken as serialized bytes: any bytes (a CDR header and a stamp of a near step,
    then noise, cut to a map's length or not) are refused with a named problem or decode to a valid map."""
    import struct

    header = (b"\x00\x01" if little else b"\x00\x00") + b"\x00\x00"
    stamp = struct.pack("<iI" if little else ">iI", 0, step * 100_000_000)
    data = header + stamp + body
    if exact:
        size = agent.grid_bytes[-1]
        data = (data + bytes(size))[:size]
    for sub in agent.subscriptions:
        if sub.raw:
            sub.callback(data)
    handler_errors = [kind for (_, kind) in agent.rejections.counts if kind.startswith("handler error")]
    assert handler_errors == [], handler_errors
    for obs in agent.obs.values():
        for kind in ("local_map", "transmission_map"):
            if kind in obs:
                assert obs[kind].shape == (50, 50) and set(np.unique(obs[kind])) <= {0, 1, 2}
