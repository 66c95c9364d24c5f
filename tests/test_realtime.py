"""The real-time world (`dmarl_sim.realtime`) and teams on the goal interface in it (`dmarl realtime`): robots drive
at their speed, see a disc that walls occlude, plan on their own maps and stop at walls they did not know; the
learned model and the goal-publishing rules run from the same starts, in simulated seconds."""

import json

import numpy as np
import pytest

from dmarl_core.cells import FREE
from dmarl_core.maps import write_map_yaml
from dmarl_sim.realtime import SEEN_FREE, SEEN_WALL, UNSEEN, RealtimeSettings, RealtimeWorld
from dmarl_sim.slam_maps import SlamStyle, slam_style_map


def corridor_world(**settings) -> RealtimeWorld:
    free = np.ones((40, 200), bool)  # 2 m x 10 m at 0.05 m
    free[:, 100:102] = False  # a wall across it, with a door at the top
    free[30:38, 100:102] = True
    return RealtimeWorld(free, 0.05, (0.0, 0.0), 0.5, [(1.0, 0.5)], RealtimeSettings(**settings))


def test_a_robot_drives_at_its_speed_and_walls_occlude_what_it_sees():
    world = corridor_world(speed=0.5, sense_range=3.0)
    seen = world.seen[0]
    assert seen[10, 75] == SEEN_FREE and seen[10, 85] == UNSEEN  # a 3 m disc around x = 1 m
    assert world.set_goal(0, 3.25, 0.75)
    for _ in range(20):  # 2 s at 0.5 m/s: 1 m of its 2.3 m
        world.tick()
    r = world.robots[0]
    assert r.distance == pytest.approx(1.0, abs=1e-6) and not world.idle(0)
    for _ in range(40):
        world.tick()
    assert world.idle(0) and (r.x, r.y) == pytest.approx((3.25, 0.75))
    assert world.seen[0, 10, 99] == SEEN_FREE and world.seen[0, 10, 100] == SEEN_WALL
    assert (world.seen[0, 5:25, 103:] == UNSEEN).all()  # behind the wall, within range: not seen


def test_a_robot_plans_on_its_own_map_and_stops_at_a_wall_it_did_not_know():
    world = corridor_world(speed=2.0, sense_range=0.5)  # it sees too little to know the wall in advance
    assert world.set_goal(0, 7.25, 0.75)  # unknown cells count as passable: straight at the wall
    for _ in range(200):
        world.tick()
        if world.idle(0):
            break
    r = world.robots[0]
    assert r.x < 5.0 and r.stops >= 1, (r.x, r.stops)  # stopped before the wall, which its map now holds
    assert (world.seen[0, 0:5, 100] == SEEN_WALL).all()
    for _ in range(2000):  # planned again from where it stands whenever it stops (as the driver does): the door
        if world.idle(0):
            if (r.x, r.y) == pytest.approx((7.25, 0.75)):
                break
            assert world.set_goal(0, 7.25, 0.75)
        world.tick()
    assert (r.x, r.y) == pytest.approx((7.25, 0.75)) and max(y for _x, y in r.trajectory) > 1.4
    assert all(x < 5.0 or y > 1.4 or x > 5.1 for x, y in r.trajectory)  # never through the wall


def test_teams_on_the_goal_interface_explore_a_slam_map_in_simulated_seconds(tmp_path):
    from dmarl_tools.realtime_eval import Pace, compare_realtime

    pixels = slam_style_map(np.random.default_rng(4), SlamStyle(width_px=240, height_px=240, blobs=2, margin_px=5))
    path = write_map_yaml(tmp_path / "m.yaml", pixels, 0.05)
    settings = RealtimeSettings(comm_range=5.0, horizon=900.0)
    result = compare_realtime(["case5_mates", "nearest-frontier"], path, 2, settings, Pace(), seed=1,
                              log=lambda _line: None)
    for name, run in result["runs"].items():
        assert run["success"] and run["coverage"] >= 0.9, (name, run["coverage"])
        assert run["seconds_to_target"] < 900 and sum(run["distance_m"]) > 5 and min(run["goals"]) >= 1, name
        assert run["real_time_factor"] > 1  # faster than real time
    assert set(result["ratio_to_first"]) == {"case5_mates", "nearest-frontier"}
    assert result["ratio_to_first"]["case5_mates"] == 1.0
    assert (pixels == FREE).sum() > 0


def test_dmarl_realtime_writes_its_figures_and_names_bad_values(tmp_path, capsys):
    out = tmp_path / "rt"
    pixels = slam_style_map(np.random.default_rng(6), SlamStyle(width_px=160, height_px=160, blobs=0, margin_px=5))
    path = write_map_yaml(tmp_path / "m.yaml", pixels, 0.05)
    from dmarl_tools.cli import main  # in this process: the command line's own code, without a second start-up

    assert main(["realtime", "--map", str(path), "--agents", "2", "--with", "minpos-gain", "--horizon", "600",
                 "--out", str(out)]) == 0
    result = json.loads((out / "realtime.json").read_text())
    assert set(result["runs"]) == {"case5_mates", "minpos-gain"} and (out / "final.png").stat().st_size > 10_000
    assert "simulated s to 90%" in capsys.readouterr().err
    assert main(["realtime", "--map", str(path), "--speed", "0"]) != 0
    assert "speed must be > 0, got 0.0" in capsys.readouterr().err


def test_dmarl_launch_realtime_names_bad_values_before_anything_starts(tmp_path, capsys):
    from dmarl_tools.cli import main

    pixels = slam_style_map(np.random.default_rng(6), SlamStyle(width_px=160, height_px=160, blobs=0, margin_px=5))
    path = str(write_map_yaml(tmp_path / "m.yaml", pixels, 0.05))
    out = tmp_path / "run"
    base = ["launch", "--realtime", "--map", path, "--out", str(out), "--agents", "2"]
    for args, code, message in (
            (["--policy", "case4"], 1, "chooses primitive moves (one cell a step), which only the lockstep"),
            (["--policy", "case5_mates", "--kill", "5@10"], 1, "--kill 5@10: there are robots 0..1"),
            (["--policy", "case5_mates", "--rejoin", "0@10"], 1, "robot 0 is not killed before then (--kill)"),
            (["--policy", "case5_mates", "--kill", "0 at 10"], 1, "write ROBOT@SECONDS, e.g. 0@30"),
            (["--policy", "case5_mates", "--speed-up", "0"], 1, "--speed-up must be > 0, got 0.0"),
            (["--policy", "case5_mates", "--hosts"], 2, "--hosts is for the lockstep simulator"),
            (["--policy", "nonesuch"], 1, "nonesuch")):
        assert main(base + args) == code, args
        assert message in capsys.readouterr().err, args
    assert main(["launch", "--policy", "case5_mates", "--speed-up", "4", "--out", str(out)]) == 2
    assert "--speed-up: only with --realtime" in capsys.readouterr().err
    assert not (out / "sim.log").exists() and not (out / "metrics.json").exists()  # nothing was started
