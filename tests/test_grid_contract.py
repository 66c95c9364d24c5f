"""numpy <-> OccupancyGrid at the message boundary (DESIGN.md, the grid contract)."""

import math
from array import array

import numpy as np
import pytest
from nav_msgs.msg import OccupancyGrid
from rclpy.serialization import deserialize_message, serialize_message

from dmarl_core.config import EnvConfig
from dmarl_msgs_py.grid import (
    GridError,
    grid_from_msg,
    grid_to_msg,
    stamp_of,
    step_and_round,
    step_of,
    transmission_from_msg,
    transmission_to_msg,
)
from dmarl_sim.batch_env import BatchEnv


def test_values_layout_and_metadata():
    grid = np.full((3, 4), 2, dtype=np.int8)
    grid[0, 0] = 0  # bottom-left cell
    grid[0, 1] = 1
    grid[2, 3] = 0  # top-right cell
    msg = grid_to_msg(grid, resolution=0.5, stamp=stamp_of(12))
    assert msg.info.width == 4 and msg.info.height == 3 and msg.info.resolution == 0.5
    assert msg.header.frame_id == "map" and step_of(msg.header.stamp) == 12
    assert (msg.info.origin.position.x, msg.info.origin.position.y, msg.info.origin.orientation.w) == (0, 0, 1)
    assert msg.data.tolist() == [0, 100, -1, -1, -1, -1, -1, -1, -1, -1, -1, 0]  # grid.ravel() order
    assert isinstance(msg.data, array) and msg.data.typecode == "b"  # the fast path, not element-wise
    back = grid_from_msg(deserialize_message(serialize_message(msg), OccupancyGrid))
    np.testing.assert_array_equal(back, grid)


def test_the_fast_path_gives_the_bytes_of_plain_assignment():
    grid = np.random.default_rng(0).integers(0, 3, (40, 30)).astype(np.int8)
    fast = grid_to_msg(grid, stamp=stamp_of(3))
    slow = grid_to_msg(grid, stamp=stamp_of(3))
    slow.data = [int(v) for v in np.frombuffer(fast.data, np.int8)]  # rclpy's element-wise path
    fast_bytes, slow_bytes = serialize_message(fast), serialize_message(slow)
    # the cells close the CDR message; the header has alignment padding that Fast CDR leaves uninitialised
    assert fast_bytes[-grid.size:] == slow_bytes[-grid.size:] == grid_to_msg(grid).data.tobytes()
    assert len(fast_bytes) == len(slow_bytes)
    assert deserialize_message(fast_bytes, OccupancyGrid) == deserialize_message(slow_bytes, OccupancyGrid)


def test_steps_and_relay_rounds_travel_in_the_stamp():
    for step in (0, 1, 7, 12345):
        for rnd in (0, 1, 2, 5):
            assert step_and_round(stamp_of(step, rnd)) == (step, rnd)
    assert stamp_of(10).sec == 1 and stamp_of(10).nanosec == 0  # 0.1 s of simulation time per step


def test_probabilities_threshold_at_50():
    msg = grid_to_msg(np.zeros((1, 4), dtype=np.int8))
    msg.data = array("b", [1, 49, 50, 99])
    assert grid_from_msg(msg).tolist() == [[0, 0, 1, 1]]


@pytest.mark.parametrize(
    "mutate,match",
    [
        (lambda m: setattr(m, "data", m.data[:-1]), r"width x height = 4 x 3 = 12 but data holds 11 cells"),
        (lambda m: setattr(m.info, "width", 5), "= 15 but data holds 12"),
        (lambda m: setattr(m, "data", [0, 0, 101] + [0] * 9), "cell value 101 outside -1..100"),
        (lambda m: m.data.__setitem__(2, -7), "cell value -7 outside -1..100"),
        (lambda m: (setattr(m.info, "width", 0), setattr(m.info, "height", 0), setattr(m, "data", [])), "empty map"),
        (lambda m: setattr(m.info, "resolution", 0.05), "wrong resolution: 0.05"),
        (lambda m: setattr(m.info, "resolution", 0.0), "resolution must be positive"),
        (lambda m: setattr(m.info, "resolution", float("nan")), "resolution must be positive"),
    ],
)
def test_bad_messages_are_named(mutate, match):
    msg = grid_to_msg(np.zeros((3, 4), dtype=np.int8))
    mutate(msg)
    with pytest.raises(GridError, match=match):
        grid_from_msg(msg, expected_resolution=0.5)


def test_bad_grids_are_named():
    with pytest.raises(GridError, match="values must be 0, 1 or 2, found 3"):
        grid_to_msg(np.array([[0, 3]]))
    with pytest.raises(GridError, match="resolution must be positive, got -1"):
        grid_to_msg(np.zeros((2, 2)), resolution=-1)
    with pytest.raises(GridError, match="must be 2-D"):
        grid_to_msg(np.zeros(3))
    with pytest.raises(GridError, match="expected 5 x 5"):
        grid_from_msg(grid_to_msg(np.zeros((3, 4), dtype=np.int8)), expected_shape=(5, 5))


def test_a_transmission_map_travels_as_an_occupancy_grid_of_agents():
    """100 where an agent is, 0 where the radio range shows none, -1 beyond r_c: what a viewer should draw, and
    no free space claimed where the receiver cannot know (DESIGN.md keeps the OccupancyGrid type)."""
    env = BatchEnv(EnvConfig(), 1, autoreset=False)
    env.reset(seed=3)
    for k in range(env.num_agents):
        trans, radio = env.maps[0, k, 2], env.radio_range(0, k)
        y, x = env.pos[0, k]
        assert radio.sum() == sum(math.hypot(cy - y, cx - x) <= 10 for cy in range(50) for cx in range(50))  # r_c / l
        msg = transmission_to_msg(trans, radio, 0.5, stamp_of(4))
        wire = np.frombuffer(msg.data, np.int8).reshape(50, 50)
        assert wire[y, x] == 100 and set(np.unique(wire[~radio])) == {-1}
        assert ((wire == 100) == (trans == 1)).all() and ((wire == 0) == (radio & (trans == 0))).all()
        back = transmission_from_msg(deserialize_message(serialize_message(msg), OccupancyGrid), (50, 50), 0.5)
        np.testing.assert_array_equal(back, trans)
        in_range = [j for j in range(env.num_agents) if env.within[0, k, j]]
        assert sorted(map(tuple, np.argwhere(back == 1))) == sorted(tuple(env.pos[0, j]) for j in in_range)


def test_bad_transmission_maps_are_named():
    radio = np.zeros((3, 4), bool)
    radio[0, :2] = True
    trans = np.zeros((3, 4), np.int8)
    trans[0, 0] = 1
    with pytest.raises(GridError, match="marks an agent outside the radio range"):
        transmission_to_msg(np.ones((3, 4), np.int8), radio)
    with pytest.raises(GridError, match="values must be 0 or 1, found 2"):
        transmission_to_msg(trans + 1, radio)
    msg = transmission_to_msg(trans, radio)
    assert msg.data.tolist()[:4] == [100, 0, -1, -1]
    msg.data[1] = 57  # a probability means nothing in a map of agents
    with pytest.raises(GridError, match="transmission map cell value 57; it holds -1, 0 or 100 only"):
        transmission_from_msg(msg)
    with pytest.raises(GridError, match="expected 5 x 5"):
        transmission_from_msg(transmission_to_msg(trans, radio), expected_shape=(5, 5))
