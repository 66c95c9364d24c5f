"""The goal interface's brain (`dmarl_agent.goal_explorer`) without DDS: a SLAM map and a pose in, goals on known
free cells next to unknown space out, decided from whatever it has (stale inputs hold the goal, nothing left is
"done"), on a lattice fixed in the map frame so that a growing map and teammates' maps line up."""

import sys
from pathlib import Path

import numpy as np
import pytest

from dmarl_agent.goal_explorer import CellMap, GoalExplorer, MapError, MapImage, cells_of_image, check_map_image
from dmarl_agent.policy import load_policy
from dmarl_core.cells import FREE, OCCUPIED, UNKNOWN
from dmarl_sim.slam_maps import SlamStyle, slam_style_map

sys.path.insert(0, str(Path(__file__).parent))
from standin_robot import StandIn  # noqa: E402  (the test's own stand-in robot, pure part)

POLICY = load_policy("case5_mates")


def building(seed: int = 1, side: int = 300) -> np.ndarray:
    return slam_style_map(np.random.default_rng(seed), SlamStyle(width_px=side, height_px=side, blobs=0, speckle=0,
                                                                 margin_px=5))


def wire(seen: np.ndarray) -> np.ndarray:
    return seen.astype(np.int8)  # the stand-in's -1 / 0 / 100 are OccupancyGrid values already


def test_one_robot_explores_a_slam_map_to_the_end_with_goals_on_known_free_frontier_cells():
    robot = StandIn(building() == FREE, 0.05, 3.0, 0.5)
    explorer = GoalExplorer(POLICY, 0)
    t, goals = 0.0, 0
    for _ in range(1500):
        explorer.set_map(MapImage(wire(robot.seen), 0.05, (0.0, 0.0)), t)
        explorer.set_pose((robot.x + 0.5) * 0.05, (robot.y + 0.5) * 0.05, t)
        decision = explorer.decide(t)
        if decision.state == "done":
            break
        assert decision.state == "exploring", decision
        if decision.goal_changed:
            gx, gy = (int(v / 0.05) for v in decision.goal)
            assert robot.seen[gy, gx] == 0  # known free in the map it was given
            near = robot.seen[max(0, gy - 20) : gy + 21, max(0, gx - 20) : gx + 21]
            assert (near == -1).any()  # next to unknown space (within the goal's cell and its neighbours)
            assert robot.go_to(gy, gx)
            goals += 1
        robot.drive(0.5)
        t += 0.5
    assert decision.state == "done" and decision.goal is None and robot.coverage() >= 0.9, robot.coverage()
    assert goals >= 5 and explorer.counts["goals"] == goals


def test_stale_inputs_hold_the_goal_and_say_so_and_a_robot_waits_for_both():
    explorer = GoalExplorer(POLICY, 0, map_timeout=5.0, pose_timeout=1.0)
    assert explorer.decide(0.0).reason == "no map and no pose yet"
    seen = np.full((100, 100), -1, np.int8)
    seen[40:60, 40:60] = 0
    explorer.set_map(MapImage(seen, 0.05, (0.0, 0.0)), 0.0)
    assert explorer.decide(0.0).reason == "no pose yet"
    explorer.set_pose(2.5, 2.5, 0.0)
    first = explorer.decide(0.5)
    assert first.state == "exploring" and first.goal_changed and first.goal is not None
    held = explorer.decide(1.6)
    assert held.state == "stale" and held.goal == first.goal and not held.goal_changed
    assert held.reason == "pose is 1.6 s old (limit 1 s): the goal is held"
    explorer.set_pose(2.5, 2.5, 7.0)
    assert "map is 7.0 s old (limit 5 s)" in explorer.decide(7.0).reason


def test_a_map_with_nothing_left_is_done_and_a_robot_off_free_space_is_blocked():
    walled = np.full((60, 60), 100, np.int8)
    walled[10:50, 10:50] = 0  # a closed room, all seen: no frontier
    explorer = GoalExplorer(POLICY, 0)
    explorer.set_map(MapImage(walled, 0.05, (0.0, 0.0)), 0.0)
    explorer.set_pose(1.5, 1.5, 0.0)
    done = explorer.decide(0.0)
    assert done.state == "done" and done.goal is None and done.reason == "no frontier left that the robot can reach"
    explorer.set_pose(-20.0, -20.0, 0.0)
    assert explorer.decide(0.0).state == "blocked"


def test_done_waits_for_a_map_from_after_the_last_goal_ended():
    """A robot that reaches its last goal before its SLAM map shows what it saw there: the unknown cells around
    the goal then count as walls and no frontier is left, but the explorer waits for a newer map before it says
    "done" (with the old map, an explorer that exits when done would leave whatever lay beyond unexplored)."""
    room = np.full((60, 60), 100, np.int8)
    room[10:50, 10:50] = 0
    room[20:30, 40:50] = -1  # one unknown cell of 0.5 m inside the room
    explorer = GoalExplorer(POLICY, 0)
    explorer.set_map(MapImage(room, 0.05, (0.0, 0.0)), 0.0)
    explorer.set_pose(1.5, 1.5, 0.0)
    first = explorer.decide(0.0)
    assert first.state == "exploring" and first.goal is not None
    explorer.set_pose(*first.goal, 1.0)  # arrived; no map since
    waiting = explorer.decide(1.0)
    assert waiting.state == "waiting" and waiting.goal is None, waiting
    assert waiting.reason == "no frontier left in a map from before the last goal ended: waiting for a newer map"
    explorer.set_map(MapImage(room, 0.05, (0.0, 0.0)), 1.5)  # the next map, still with that cell unseen
    assert explorer.decide(2.0).state == "done"
    once = GoalExplorer(POLICY, 0, map_timeout=0.0)  # a map_server map published once: no newer one will come
    once.set_map(MapImage(room, 0.05, (0.0, 0.0)), 0.0)
    once.set_pose(1.5, 1.5, 0.0)
    once.set_pose(*once.decide(0.0).goal, 1.0)
    assert once.decide(1.0).state == "done"


def test_a_growing_map_and_a_teammates_map_line_up_on_the_lattice():
    seen = np.full((40, 40), -1, np.int8)
    seen[10:30, 10:30] = 0
    a = cells_of_image(MapImage(seen, 0.05, (0.0, 0.0)), 0.5)
    # the same pixels, the map grown by 17 pixels to the left and 3 down (origin moved): the same cells
    grown = np.full((43, 57), -1, np.int8)
    grown[3:, 17:] = seen
    b = cells_of_image(MapImage(grown, 0.05, (-0.85, -0.15)), 0.5)
    ya, xa = a.corner
    yb, xb = b.corner
    assert (yb, xb) == (-1, -2)
    np.testing.assert_array_equal(b.cells[ya - yb : ya - yb + 4, xa - xb : xa - xb + 4], a.cells)
    explorer = GoalExplorer(POLICY, 0)
    explorer.set_map(MapImage(seen, 0.05, (0.0, 0.0)), 0.0)
    explorer.set_pose(1.0, 1.0, 0.0)
    explorer.decide(0.0)
    explorer.add_shared(1, CellMap(np.full((4, 6), FREE, np.int8), (0, 4)))  # a teammate's cells east of it
    explorer.set_map(MapImage(grown, 0.05, (-0.85, -0.15)), 0.1)
    explorer.decide(0.1)
    assert explorer.corner == (-1, -2) and explorer.shape == (5, 12)
    merged = explorer.shareable().cells
    assert (merged[1:5, 6:12] == FREE).all()  # the teammate's cells are on the merged map, where they lie
    assert explorer.memory.sighted.shape[1:] == (5, 12)


def test_maps_the_goal_interface_cannot_use_are_named():
    with pytest.raises(MapError, match="rotated"):
        check_map_image(10, 10, 0.05, (0.0, 0.0, 0.3), 100)
    with pytest.raises(MapError, match="holds 99 values, its info says 10 x 10"):
        check_map_image(10, 10, 0.05, (0.0, 0.0, 0.0), 99)
    with pytest.raises(MapError, match="coarser than the policy's 0.5 m cells"):
        cells_of_image(MapImage(np.zeros((4, 4), np.int8), 1.0, (0.0, 0.0)), 0.5)
    # occupancy percentages: map_server's thresholds; -1 unknown
    values = np.array([[0, 19, 20, 65], [66, 100, -1, 50]], np.int8)
    cells = cells_of_image(MapImage(values, 0.5, (0.0, 0.0)), 0.5).cells
    np.testing.assert_array_equal(cells, [[FREE, FREE, UNKNOWN, UNKNOWN], [OCCUPIED, OCCUPIED, UNKNOWN, UNKNOWN]])


def test_a_robot_with_the_heading_convention_leans_towards_its_own_heading():
    """A model whose rules hold the heading convention: robot k of the team takes heading 2 pi k / n on its map."""
    from dataclasses import replace

    from dmarl_agent.policy import FrontierPolicy

    policy = FrontierPolicy(POLICY.actor, POLICY.cfg, mode="greedy", rules=replace(POLICY.rules, heading_cost=4.0))
    robot = StandIn(building() == FREE, 0.05, 3.0, 0.5)
    explorer = GoalExplorer(policy, 1)
    explorer.set_map(MapImage(wire(robot.seen), 0.05, (0.0, 0.0)), 0.0)
    explorer.set_pose((robot.x + 0.5) * 0.05, (robot.y + 0.5) * 0.05, 0.0)
    assert explorer.decide(0.0).state == "exploring"
    angle = 2 * np.pi / policy.team_size
    np.testing.assert_allclose(explorer.memory.heading, [[np.sin(angle), np.cos(angle)]])
