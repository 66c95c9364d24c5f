"""Real map_server maps nobody here drew (tests/data/real_maps: TurtleBot3 world, nav2 depot and sandbox, 0.05 m
pixels): loaded as map_server reads them, resampled to the policies' 0.5 m cells by a stated rule, isolated free
specks dropped, and explored by `dmarl eval` (maps of different sizes in one folder)."""

import json
from pathlib import Path

import numpy as np
import pytest

from dmarl_core.cells import FREE, OCCUPIED, UNKNOWN
from dmarl_core.maps import RESAMPLING_RULE, MapFileError, free_regions, read_map_file, read_map_yaml, resample

REAL_MAPS = Path(__file__).with_name("data") / "real_maps"


@pytest.mark.parametrize("name,shape,origin", [("turtlebot3_world", (39, 39), (-10.0, -10.0, 0.0)),
                                               ("tb3_sandbox", (39, 39), (-10.0, -10.0, 0.0)),
                                               ("depot", (31, 61), (0.0, 0.0, 0.0))])
def test_each_real_map_becomes_a_connected_world_at_the_policy_cell_size(name, shape, origin):
    cells, resolution, file_origin = read_map_file(REAL_MAPS / f"{name}.yaml")
    assert resolution == 0.05 and file_origin == origin
    kinds = set(np.unique(cells).tolist())  # map_server's three kinds: the TurtleBot3 maps have unknown space
    assert {FREE, OCCUPIED} <= kinds and (UNKNOWN in kinds) == (name != "depot")
    world = read_map_yaml(REAL_MAPS / f"{name}.yaml", cell_size=0.5)
    assert world.grid.shape == shape and world.resolution == 0.5 and world.origin == origin
    assert free_regions(world.grid)[1] == 1 and set(np.unique(world.grid).tolist()) == {FREE, OCCUPIED}
    assert world.notes[0].startswith("resampled") and RESAMPLING_RULE in world.notes[0]
    # a free cell holds more free pixels than unknown ones and no wall that crosses it
    ys, xs = np.nonzero(world.grid == FREE)
    for y, x in zip(ys, xs):
        block = cells[10 * y:10 * y + 10, 10 * x:10 * x + 10]
        assert (block == FREE).sum() > (block == UNKNOWN).sum()
    # no free space the file marks reachable is left out of the world, beyond a named sliver (< 1 %)
    assert not any("reachable in the file" in n for n in world.notes if name != "depot"), world.notes
    with pytest.raises(MapFileError, match="coarser than the cell"):
        read_map_yaml(REAL_MAPS / f"{name}.yaml", cell_size=0.04)


def test_the_resampling_rule_and_the_map_server_modes(tmp_path):
    pixels = np.array([[FREE, FREE, FREE, OCCUPIED],
                       [FREE, FREE, OCCUPIED, OCCUPIED],
                       [FREE, UNKNOWN, FREE, FREE],
                       [UNKNOWN, UNKNOWN, UNKNOWN, FREE]], np.int8)
    # a wall around the corner of a cell closes it; free only where free pixels outnumber unknown ones
    np.testing.assert_array_equal(resample(pixels, 2), [[FREE, OCCUPIED], [UNKNOWN, FREE]])
    np.testing.assert_array_equal(resample(pixels[:3, :3], 2), [[FREE, OCCUPIED], [UNKNOWN, UNKNOWN]])  # edge pad
    image = np.array([[0, 100, 255], [254, 205, 10]], np.uint8)  # top row first, as the PGM holds it
    (tmp_path / "m.pgm").write_bytes(b"P5\n3 2\n255\n" + image.tobytes())
    base = "image: m.pgm\nresolution: 0.5\norigin: [0, 0, 0]\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    for mode, negate, top, bottom in (
            ("trinary", 0, [OCCUPIED, UNKNOWN, FREE], [FREE, UNKNOWN, OCCUPIED]),
            ("trinary", 1, [FREE, UNKNOWN, OCCUPIED], [OCCUPIED, OCCUPIED, FREE]),  # 205 reads as p = 0.8
            ("scale", 0, [OCCUPIED, UNKNOWN, FREE], [FREE, UNKNOWN, OCCUPIED]),
            ("raw", 0, [FREE, OCCUPIED, UNKNOWN], [UNKNOWN, UNKNOWN, FREE])):  # raw: the value is the percentage
        (tmp_path / "m.yaml").write_text(base + f"mode: {mode}\nnegate: {negate}\n")
        cells, _, _ = read_map_file(tmp_path / "m.yaml")
        np.testing.assert_array_equal(cells, [bottom, top], err_msg=f"{mode} negate={negate}")
    (tmp_path / "m.yaml").write_text(base + "mode: sometimes\n")
    with pytest.raises(MapFileError, match="mode must be one of"):
        read_map_file(tmp_path / "m.yaml")


def test_eval_explores_a_folder_of_real_maps_of_different_sizes(tmp_path, capsys):
    from dmarl_tools.cli import main  # the command line's own code, in this process

    out = tmp_path / "eval.json"
    assert main(["eval", "--policy", "case5_mates", "--maps-dir", str(REAL_MAPS), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "map depot.yaml: resampled 604 x 307 pixels of 0.05 m to 61 x 31 cells of 0.5 m" in err
    assert "map depot.yaml: kept the largest free region (1538 cells, 384.5 m²); dropped 6" in err
    result = json.loads(out.read_text())
    assert result["maps"] == ["depot", "tb3_sandbox", "turtlebot3_world"]
    assert all(m["success"] for m in result["per_map"]), result["per_map"]


def test_the_world_is_checked_before_any_process_starts_with_the_launchers_flags(tmp_path, capsys):
    """The launcher builds the world the simulator will build before it starts anything: a map that cannot hold
    the team, or a test map with starts for another team size, is named in the launcher's own terms."""
    from dmarl_core.maps import write_map_yaml
    from dmarl_tools.cli import main  # the command line's own code, in this process

    write_map_yaml(tmp_path / "tiny.yaml", np.zeros((30, 30), np.int8), 0.05)  # 1.5 m: 3 x 3 cells of 0.5 m
    for args, message in ((["--agents", "3"], "test map 0 has starts for 4 agents, the world has --agents 3; use "
                                              "--map-seed or --map"),
                          (["--map", str(tmp_path / "tiny.yaml"), "--agents", "16"],
                           "exceeds the 9 free cells of the map")):
        assert main(["launch", "--policy", "case5_mates", "--out", str(tmp_path / "o"), *args]) == 1
        err = capsys.readouterr().err
        assert message in err, err
        assert not (tmp_path / "o" / "sim.log").exists()  # nothing was started


def test_run_pictures_are_labelled_and_sized_for_any_map():
    """A run picture has a title, panel captions, axes in metres and a legend, and keeps its panels near
    PANEL_PX pixels: a 200 x 200 world with 16 agents gives rows of five 200-pixel panels, not 3072-pixel ones."""
    from dmarl_sim.render import PANELS_PER_ROW, run_figure

    for h, w, agents in ((50, 50, 4), (200, 200, 16), (31, 61, 4)):
        truth = np.zeros((h, w), np.int8)
        maps = np.full((agents, h, w), UNKNOWN, np.int8)
        traj = np.zeros((agents, 3, 2), np.int64)
        image = run_figure(truth, maps.min(0), traj, maps, 0.5, (-10.0, -10.0), title="a title")
        rows = -(-(agents + 1) // PANELS_PER_ROW)
        assert image.shape[1] <= PANELS_PER_ROW * (46 + 400 + 14) + 14 and image.shape[0] <= 30 + rows * 460 + 24
        assert (image[:20, :120] < 100).any()  # the title is drawn
        assert (image[-22:, :60] < 100).any()  # so is the legend


def test_the_launch_takes_the_worlds_radio_and_sensing_range_and_names_what_does_not_fit(tmp_path, capsys):
    from dmarl_bringup.spec import LaunchRequest, LaunchSpec
    from dmarl_bringup.team import run_parameters
    from dmarl_tools.cli import main

    spec = LaunchSpec.check(LaunchRequest(Path("case5_mates"), tmp_path / "o", comm_range=2.5, agents=6,
                                          map_seed=3))
    assert spec.world.comm_range == 2.5 and spec.num_agents == 6
    assert run_parameters(spec.world, spec.where).shared["comm_range"] == 2.5  # what every node reads (/**)
    assert main(["launch", "--policy", "case5_mates", "--detection-range", "1.5", "--out", str(tmp_path / "o")]) == 1
    assert "trained with detection_range=1.0, the environment has 1.5: its candidates'" in capsys.readouterr().err
    assert main(["launch", "--policy", "case4", "--comm-range", "2.5", "--out", str(tmp_path / "o")]) == 1
    assert "trained with comm_range=5.0, the environment has 2.5" in capsys.readouterr().err
    assert main(["launch", "--policy", "case5_mates", "--family", "rooms", "--out", str(tmp_path / "o")]) == 1
    assert "--family rooms is a generator of maps: give --map-seed" in capsys.readouterr().err
    rooms = LaunchSpec.check(LaunchRequest(Path("case5_mates"), tmp_path / "o", family="rooms", map_seed=3))
    assert rooms.world.map_family == "rooms"
    assert not (tmp_path / "o" / "sim.log").exists()
