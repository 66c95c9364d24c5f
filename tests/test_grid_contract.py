"""numpy <-> OccupancyGrid at the message boundary (DESIGN.md, the grid contract)."""

import numpy as np
import pytest

from dmarl_msgs_py.grid import GridError, grid_from_msg, grid_to_msg, stamp_of, step_of
from dmarl_msgs_py.msg import OccupancyGrid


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
    back = grid_from_msg(OccupancyGrid.deserialize(msg.serialize()))
    np.testing.assert_array_equal(back, grid)


def test_probabilities_threshold_at_50():
    msg = grid_to_msg(np.zeros((1, 4), dtype=np.int8))
    msg.data = np.array([1, 49, 50, 99], dtype=np.int8)
    assert grid_from_msg(msg).tolist() == [[0, 0, 1, 1]]


@pytest.mark.parametrize(
    "mutate,match",
    [
        (lambda m: setattr(m, "data", m.data[:-1]), r"width x height = 4 x 3 = 12 but data holds 11 cells"),
        (lambda m: setattr(m.info, "width", 5), "= 15 but data holds 12"),
        (lambda m: m.data.__setitem__(2, 101), "cell value 101 outside -1..100"),
        (lambda m: m.data.__setitem__(2, -7), "cell value -7 outside -1..100"),
        (lambda m: setattr(m.info, "resolution", 0.0), "resolution must be positive"),
        (lambda m: setattr(m.info, "resolution", float("nan")), "resolution must be positive"),
    ],
)
def test_bad_messages_are_named(mutate, match):
    msg = grid_to_msg(np.zeros((3, 4), dtype=np.int8))
    mutate(msg)
    with pytest.raises(GridError, match=match):
        grid_from_msg(msg)


def test_bad_grids_are_named():
    with pytest.raises(GridError, match="values must be 0, 1 or 2, found 3"):
        grid_to_msg(np.array([[0, 3]]))
    with pytest.raises(GridError, match="resolution must be positive, got -1"):
        grid_to_msg(np.zeros((2, 2)), resolution=-1)
    with pytest.raises(GridError, match="must be 2-D"):
        grid_to_msg(np.zeros(3))
    with pytest.raises(GridError, match="expected 5 x 5"):
        grid_from_msg(grid_to_msg(np.zeros((3, 4), dtype=np.int8)), expected_shape=(5, 5))
