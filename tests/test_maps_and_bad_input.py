"""Map generation, map_server files, the test set, and clear errors for bad input."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dmarl_core.config import ConfigError, EnvConfig
from dmarl_core.maps import (
    MapFileError,
    free_regions,
    generate_map,
    read_map_yaml,
    write_map_yaml,
)
from dmarl_sim.batch_env import BatchEnv
from dmarl_sim.env import parallel_env
from dmarl_sim.testmaps import TESTSET_SIZE, load_testset, make_testset
from dmarl_sim.testmaps import testset_dir as shipped_testset_dir


@pytest.mark.parametrize(
    "family,density", [("rect", 0.0), ("rect", 0.2), ("rect", 0.35), ("rooms", 0.2), ("rooms", 0.35)]
)
def test_generated_maps_have_one_free_region_near_the_density(family, density):
    for seed in range(5):
        grid = generate_map(np.random.default_rng(seed), 50, density, family)
        _, count = free_regions(grid)
        assert count == 1
        assert grid.mean() == pytest.approx(density, abs=0.08)


def test_map_server_round_trip(tmp_path):
    grid = generate_map(np.random.default_rng(1), 30, 0.2)
    write_map_yaml(tmp_path / "m.yaml", grid, 0.5, origin=(1.0, 2.0, 0.0))
    loaded = read_map_yaml(tmp_path / "m.yaml")
    np.testing.assert_array_equal(loaded.grid, grid)
    assert loaded.resolution == 0.5 and loaded.origin == (1.0, 2.0, 0.0)
    # row 0 is the bottom: the PGM's last image row is grid row 0
    pgm = (tmp_path / "m.pgm").read_bytes()
    last_row = np.frombuffer(pgm[-30:], dtype=np.uint8)
    np.testing.assert_array_equal(last_row == 0, grid[0] == 1)


def test_disconnected_and_malformed_map_files_are_named(tmp_path):
    grid = np.zeros((10, 10), dtype=np.int8)
    grid[:, 5] = 1
    write_map_yaml(tmp_path / "split.yaml", grid, 0.5)
    split = read_map_yaml(tmp_path / "split.yaml")  # the largest free region is the world; the rest is named
    assert (split.grid == 0).sum() == 50 and split.notes == (
        "kept the largest free region (50 cells, 12.5 m²); dropped 1 not connected to it (10 m²)",)
    (tmp_path / "bad.yaml").write_text("image: bad.pgm\nresolution: -1\norigin: [0, 0, 0]\n")
    with pytest.raises(MapFileError, match="resolution must be positive, got -1"):
        read_map_yaml(tmp_path / "bad.yaml")
    (tmp_path / "trunc.yaml").write_text("image: trunc.pgm\nresolution: 0.5\norigin: [0, 0, 0]\n")
    (tmp_path / "trunc.pgm").write_bytes(b"P5\n10 10\n255\n" + bytes(40))
    with pytest.raises(MapFileError, match="PGM data holds 40 bytes, expected 10x10=100"):
        read_map_yaml(tmp_path / "trunc.yaml")
    (tmp_path / "nokey.yaml").write_text("image: x.pgm\n")
    with pytest.raises(MapFileError, match="missing key 'resolution'"):
        read_map_yaml(tmp_path / "nokey.yaml")
    with pytest.raises(MapFileError, match="no such map file"):
        read_map_yaml(tmp_path / "absent.yaml")


def test_writes_are_atomic_and_keep_the_old_file_on_failure(tmp_path):
    grid = generate_map(np.random.default_rng(1), 12, 0.2)
    path = write_map_yaml(tmp_path / "m.yaml", grid, 0.5)
    before = path.read_bytes()
    with pytest.raises(ValueError):
        write_map_yaml(tmp_path / "m.yaml", np.zeros(5), 0.5)
    assert path.read_bytes() == before
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(comm_range=-1.0), "comm_range must be positive, got -1.0"),
        (dict(detection_range=0.0), "detection_range must be positive"),
        (dict(detection_range=0.7), "whole number of cells"),
        (dict(reward_case=6), "reward_case must be one of"),
        (dict(num_agents=0), "num_agents must be >= 1"),
        (dict(num_agents=101, grid_size=10), "num_agents=101 exceeds"),
        (dict(obstacle_density=0.95), "obstacle_density must be in"),
        (dict(start_placement="corner"), "start_placement must be one of"),
        (dict(coverage_target=0.0), "coverage_target must be in"),
    ],
)
def test_bad_config_values_are_named(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        EnvConfig(**kwargs)


def test_more_agents_than_free_cells_and_bad_actions():
    grid = np.ones((6, 6), dtype=np.int8)
    grid[2, 2:4] = 0
    env = parallel_env(grid_size=6, num_agents=3)
    with pytest.raises(ValueError, match="num_agents=3 exceeds the 2 free cells"):
        env.reset(options={"map": grid})
    env = parallel_env(grid_size=10, num_agents=2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action 10 is outside 0..9"):
        env.step({"agent_0": 10, "agent_1": 0})
    batch = BatchEnv(EnvConfig(grid_size=10, num_agents=2), 2)
    batch.reset(seed=0)
    with pytest.raises(ValueError, match="action -1 is outside 0..9"):
        batch.step(np.array([[0, 1], [-1, 2]]))
    with pytest.raises(ValueError, match="actions must have shape"):
        batch.step(np.zeros((3, 2), dtype=int))


def test_shipped_test_set_is_frozen_and_regenerates_from_its_seeds(tmp_path):
    cases = load_testset()
    assert len(cases) == TESTSET_SIZE
    make_testset(tmp_path, EnvConfig())
    again = load_testset(tmp_path)
    for a, b in zip(cases, again):
        np.testing.assert_array_equal(a.grid, b.grid)
        np.testing.assert_array_equal(a.starts, b.starts)
    assert (shipped_testset_dir() / "manifest.json").read_text() == (tmp_path / "manifest.json").read_text().replace(
        tmp_path.name, "v1"
    )


def test_changed_test_map_is_detected(tmp_path):
    make_testset(tmp_path, EnvConfig(), count=2)
    pgm = tmp_path / "map_00.pgm"
    data = bytearray(pgm.read_bytes())
    data[-1] ^= 0xFF
    pgm.write_bytes(bytes(data))
    with pytest.raises(MapFileError, match="checksum differs"):
        load_testset(tmp_path)


def test_cli_reports_bad_values_and_exits_nonzero(capsys):
    from dmarl_tools.cli import main

    run = [sys.executable, "-m", "dmarl_tools.cli"]  # once through the real process: its exit code and stderr
    r = subprocess.run(run + ["train", "--case", "7", "--total-steps", "1"], capture_output=True, text=True)
    assert r.returncode == 2 and "reward_case must be one of (1, 2, 3, 4, 5), got 7" in r.stderr
    assert main(["eval", "--policy", "nonesuch"]) == 2
    assert "'nonesuch' is neither a baseline" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:  # argparse's own refusal
        main(["eval", "--policy", "frontier", "--maps", "0"])
    assert exit_.value.code == 2 and "must be >= 1, got 0" in capsys.readouterr().err


def test_a_place_that_cannot_be_written_is_named_before_any_work(tmp_path, capsys):
    from dmarl_bringup.spec import LaunchError, LaunchRequest, LaunchSpec
    from dmarl_tools.cli import main

    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    assert main(["eval", "--policy", "frontier", "--maps", "1", "--out", str(blocker / "r.json")]) == 2
    assert "--out" in (err := capsys.readouterr().err) and "a part of the path is a file, not a folder" in err
    assert main(["train", "--total-steps", "1", "--out", str(blocker / "model")]) == 2
    assert "cannot write there" in capsys.readouterr().err
    model = Path(__file__).resolve().parents[1] / "models" / "case4"
    with pytest.raises(LaunchError, match="--record .*cannot write there"):
        LaunchSpec.check(LaunchRequest(model, tmp_path / "out", record=blocker / "bag", horizon=10))


def test_a_map_file_with_a_nan_origin_is_named(tmp_path):
    path = write_map_yaml(tmp_path / "m.yaml", np.zeros((8, 8), np.int8), 0.5)
    path.write_text(path.read_text().replace("origin:\n- 0.0\n", "origin:\n- .nan\n"))
    with pytest.raises(MapFileError, match="origin must be finite numbers"):
        read_map_yaml(path)
