"""The map loader's resampling rule on maps as SLAM leaves them (`maps.resample`, `maps.read_map_yaml`): a wall of
one or two pixels closes every cell it crosses at any angle, a door stays a door at any offset, speckle and an
unknown fringe close no cell, the free space the file marks reachable is the world (what is dropped is named
with its area; a map cut short is refused), and the limits are a real map's: cells after resampling, up to 10⁸
pixels, any ratio of pixel to cell."""


import numpy as np
import pytest

from dmarl_core.cells import FREE, OCCUPIED, UNKNOWN
from dmarl_core.config import EnvConfig
from dmarl_core.maps import MapFileError, free_regions, read_map_yaml, resample, write_map_yaml
from dmarl_sim.slam_maps import SlamStyle, slam_style_map

PIXEL = 0.05  # 10 pixels a side of a 0.5 m cell


def room(size: int = 200) -> np.ndarray:
    """A free square of `size` pixels inside a wall of two pixels."""
    pixels = np.full((size, size), OCCUPIED, np.int8)
    pixels[2:-2, 2:-2] = FREE
    return pixels


def wall_across(pixels: np.ndarray, angle_deg: float, offset: float, thickness: float) -> np.ndarray:
    """The pixels within thickness/2 of the line through the centre (shifted by `offset` pixels) at an angle; a
    thickness of 1 is the thinnest line a robot cannot cross diagonally at the file's pixels."""
    h, w = pixels.shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    a = np.radians(angle_deg)
    thickness *= abs(np.sin(a)) + abs(np.cos(a))
    distance = (xs - w / 2) * np.sin(a) - (ys - h / 2) * np.cos(a) - offset
    return np.abs(distance) <= thickness / 2


def load(tmp_path, pixels: np.ndarray, name: str = "m", resolution: float = PIXEL, cell: float = 0.5):
    write_map_yaml(tmp_path / f"{name}.yaml", pixels, resolution)
    return read_map_yaml(tmp_path / f"{name}.yaml", cell)


@pytest.mark.parametrize("angle", [0, 17, 45, 62, 90])
@pytest.mark.parametrize("thickness", [1.0, 2.0])
def test_a_thin_wall_at_any_angle_and_offset_separates_the_rooms_it_divides(tmp_path, angle, thickness):
    for offset in (0.0, 3.3, 5.0, 7.5):
        pixels = room()
        pixels[wall_across(pixels, angle, offset, thickness)] = OCCUPIED
        pixel_regions = free_regions(np.where(pixels == FREE, FREE, OCCUPIED))[1]
        assert pixel_regions == 2, (angle, offset)  # the line really divides the room
        world = load(tmp_path, pixels)
        dropped = [n for n in world.notes if n.startswith("kept the largest")]
        # no cell lets a robot through the wall: the smaller room is dropped (and named), not joined
        assert dropped and "dropped" in dropped[0] and "reachable in the file" not in dropped[0], (angle, offset)


@pytest.mark.parametrize("door_m", [1.2, 0.6])
def test_a_door_stays_a_door_at_any_offset_and_speckle_closes_no_cell(tmp_path, door_m):
    door = round(door_m / PIXEL)
    for offset in range(10):
        pixels = room()
        y = 100 + offset // 2
        pixels[y : y + 2, :] = OCCUPIED  # a wall of two pixels across the room...
        x = 80 + offset
        pixels[y : y + 2, x : x + door] = FREE  # ...with a door in it
        rng = np.random.default_rng(offset)
        inside = np.argwhere(pixels[4:-4, 4:-4] == FREE) + 4
        specks = inside[rng.random(len(inside)) < 0.004]
        pixels[specks[:, 0], specks[:, 1]] = OCCUPIED
        world = load(tmp_path, pixels)
        assert free_regions(world.grid)[1] == 1 and not any("dropped" in n for n in world.notes), world.notes
        # both rooms are whole: every cell away from the walls is free, speckle or not
        both_sides = world.grid[1:-1, 1:-1]
        wall_rows = {y // 10, (y + 1) // 10}
        for row in range(1, world.grid.shape[0] - 1):
            if row not in wall_rows:
                assert (both_sides[row - 1] == FREE).all(), (offset, row)
        assert "speckle pixels filtered" in world.notes[0]


def test_an_unknown_fringe_along_a_wall_closes_no_cell_and_a_cell_mostly_unknown_is_a_wall():
    pixels = np.full((20, 20), FREE, np.int8)
    pixels[:, :3] = UNKNOWN  # 30 % of the left cells: SLAM's grey fringe
    pixels[10:, 10:] = UNKNOWN
    pixels[10:, 10:13] = FREE  # 30 % free, 70 % unknown
    np.testing.assert_array_equal(resample(pixels, 10), [[FREE, FREE], [FREE, UNKNOWN]])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_slam_style_map_keeps_its_rooms_connected(tmp_path, seed):
    pixels = slam_style_map(np.random.default_rng(seed))
    assert pixels.shape == (600, 600)
    world = load(tmp_path, pixels)
    labels, count = free_regions(np.where(pixels == FREE, FREE, OCCUPIED))
    reachable_m2 = np.bincount(labels.ravel())[1:].max() * PIXEL**2
    kept_m2 = (world.grid == FREE).sum() * 0.25
    assert free_regions(world.grid)[1] == 1
    assert not any("reachable in the file" in n for n in world.notes), world.notes
    # the walls take their cells; the rooms are all there (the old any-pixel rule kept a third of them)
    assert kept_m2 >= 0.75 * reachable_m2, (kept_m2, reachable_m2)


def test_a_map_that_resampling_would_cut_short_is_refused_with_its_areas(tmp_path):
    pixels = room()
    pixels[90:120, :] = OCCUPIED  # a wall 1.5 m thick...
    pixels[90:120, 100:103] = FREE  # ...that a tunnel of 15 cm crosses: reachable at the file's pixels only
    with pytest.raises(MapFileError, match=r"at 0.5 m cells, [0-9.]+ m² of the [0-9.]+ m² of free space the map "
                                           r"marks reachable is cut off .*use a smaller cell_size"):
        load(tmp_path, pixels)
    assert free_regions(load(tmp_path, pixels, cell=0.05).grid)[1] == 1  # at its own pixels it is whole


def test_a_room_the_file_leaves_closed_is_dropped_and_named_with_its_area(tmp_path):
    pixels = room()
    pixels[:, 150:152] = OCCUPIED  # a closed room 2.4 m wide on the right
    world = load(tmp_path, pixels)
    (kept,) = [n for n in world.notes if n.startswith("kept")]
    assert "dropped 1 not connected to it" in kept and " m²)" in kept and "reachable" not in kept, kept


def test_a_warehouse_map_at_three_centimetres_loads_at_any_cell_size(tmp_path, capsys):
    """1006 x 1674 pixels at 0.03 m (1.7 M pixels): 16.67 pixels a cell of 0.5 m, 61 x 101 cells. The cell limit
    applies to the cells, so `dmarl eval --maps-dir` explores it, and the launcher's world check takes it."""
    from dmarl_sim.sim_node import choose_world

    pixels = slam_style_map(np.random.default_rng(5), SlamStyle(width_px=1006, height_px=1674, resolution=0.03,
                                                                wall_px=3))
    (tmp_path / "maps").mkdir()
    write_map_yaml(tmp_path / "maps" / "warehouse.yaml", pixels, 0.03)
    world = read_map_yaml(tmp_path / "maps" / "warehouse.yaml", 0.5)
    assert world.grid.shape == (101, 61) and free_regions(world.grid)[1] == 1
    assert world.notes[0].startswith("resampled 1006 x 1674 pixels of 0.03 m to 61 x 101 cells of 0.5 m (16.667")
    case, _ = choose_world(EnvConfig(), 0, str(tmp_path / "maps" / "warehouse.yaml"), -1, seed=0)
    np.testing.assert_array_equal(case.grid, world.grid)
    out = tmp_path / "eval.json"
    from dmarl_tools.cli import main  # the command line's own code, in this process

    assert main(["eval", "--policy", "case5_mates", "--maps-dir", str(tmp_path / "maps"), "--horizon", "40",
                 "--out", str(out)]) == 0 and out.exists()
    assert "warehouse.yaml: resampled 1006 x 1674 pixels" in capsys.readouterr().err


def test_the_limits_are_a_real_maps_pixels_and_the_worlds_cells(tmp_path):
    # an image header beyond 10⁸ pixels is refused before anything is read
    (tmp_path / "huge.pgm").write_bytes(b"P5\n20000 20000\n255\n" + bytes(16))
    (tmp_path / "huge.yaml").write_text("image: huge.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    with pytest.raises(MapFileError, match="20000x20000 pixels is more than the 100000000 an image may have"):
        read_map_yaml(tmp_path / "huge.yaml", 0.5)
    # 4000 x 4000 pixels (16 M): too many cells at its own 0.05 m, 400 x 400 cells of 0.5 m
    big = np.zeros((4000, 4000), np.int8)
    big[[0, -1], :] = OCCUPIED
    big[:, [0, -1]] = OCCUPIED
    write_map_yaml(tmp_path / "big.yaml", big, 0.05)
    with pytest.raises(MapFileError, match="make 16000000 cells, more than the 1000000 a map may have"):
        read_map_yaml(tmp_path / "big.yaml")
    assert read_map_yaml(tmp_path / "big.yaml", 0.5).grid.shape == (400, 400)
