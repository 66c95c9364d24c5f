"""The fixed, versioned set of held-out test maps (never used for training), and map folders.

Test maps are generated from seeds in a namespace of their own (training draws maps from a different
SeedSequence), then frozen as map_server files with a manifest of seeds, start cells and checksums.
Loading checks the checksums, so a changed generator cannot silently change the test set.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from dmarl_core import seeds
from dmarl_core.config import EnvConfig
from dmarl_core.fileio import atomic_write_json
from dmarl_core.maps import MapFileError, check_starts, generate_map, read_map_yaml, sample_starts, write_map_yaml

TESTSET_VERSION = "v1"
TESTSET_SIZE = 25


@dataclass(frozen=True)
class MapCase:
    name: str
    grid: np.ndarray  # (H, W) int8, 0 free / 1 occupied
    starts: np.ndarray  # (N, 2) [y, x]


def generated_case(rng: np.random.Generator, cfg: EnvConfig, name: str) -> MapCase:
    """A generated map and its start cells, both drawn from `rng` in that order."""
    grid = generate_map(rng, cfg.grid_size, cfg.obstacle_density, cfg.map_family)
    return MapCase(name, grid, sample_starts(rng, grid, cfg.num_agents, cfg.start_placement, cfg.comm_cells))


EVAL_SETS: dict[str, tuple[dict[str, Any], str]] = {  # name: (EnvConfig overrides, description); never test maps
    "dense": ({"obstacle_density": 0.35}, "35 % rectangles, uniform starts"),
    "clustered": ({"start_placement": "clustered"}, "20 % rectangles, all agents start within r_c/2 of one cell"),
    "rooms": ({"map_family": "rooms"}, "rooms with doors + 20 % obstacles, uniform starts"),
    "rect": ({}, "20 % rectangles, uniform starts (the test maps' generator, other seeds)"),
    "paired": ({}, "the test maps' generator on a stream of its own: the maps of `dmarl compare` (100 by default)"),
}
"""Evaluation sets: a map generator (`EnvConfig.map_family`) and the world settings around it. Not to be confused
with the generators themselves (`config.MAP_FAMILIES`); `dmarl eval --family` names a set."""
# what docs/results.md reports beside the test maps
STUDY_SETS = tuple(name for name in EVAL_SETS if name not in ("rect", "paired"))


def eval_set_maps(name: str, count: int = TESTSET_SIZE, base: EnvConfig | None = None) -> list[MapCase]:
    """`count` maps of an evaluation set, with the starts of `base`'s team (default EnvConfig()) on `base`'s map
    size. Map i is drawn from the set's own stream (`seeds.eval_set_rng`)."""
    if name not in EVAL_SETS:
        raise ValueError(f"unknown evaluation set {name!r}; known: {', '.join(EVAL_SETS)}")
    cfg = (base or EnvConfig()).replace(**EVAL_SETS[name][0])
    return [generated_case(seeds.eval_set_rng(name, i), cfg, f"{name}_{i:02d}") for i in range(count)]


def world_maps(cfg: EnvConfig, count: int = TESTSET_SIZE) -> tuple[str, list[MapCase]]:
    """The maps to judge a model of the world `cfg` on, and what they are: the shipped test maps where `cfg` is
    their world (EnvConfig's team, map size, family, density and starts), else `count` maps of the evaluation set
    'rect' drawn for `cfg` itself (its team on its maps; never a training map)."""
    default = EnvConfig()
    fields = ("num_agents", "grid_size", "map_family", "obstacle_density", "start_placement", "comm_range",
              "cell_size")
    if all(getattr(cfg, f) == getattr(default, f) for f in fields):
        return "the test maps", load_testset(limit=count)
    return (f"{count} maps of evaluation set 'rect' for its world ({cfg.num_agents} agents, {cfg.grid_size} x "
            f"{cfg.grid_size} cells, {cfg.map_family})", eval_set_maps("rect", count, cfg))


def testset_dir(version: str = TESTSET_VERSION) -> Path:
    return Path(str(resources.files("dmarl_sim") / "testmaps" / version))


def make_testset(out_dir: str | Path, cfg: EnvConfig, count: int = TESTSET_SIZE) -> Path:
    """Generate the test set into out_dir (map_XX.yaml/.pgm + manifest.json)."""
    out = Path(out_dir)
    entries = []
    for i in range(count):
        case = generated_case(seeds.heldout_map_rng(i), cfg, f"map_{i:02d}")
        name, starts = case.name, case.starts
        write_map_yaml(out / f"{name}.yaml", case.grid, cfg.cell_size)
        entries.append(
            {
                "name": name,
                "yaml": f"{name}.yaml",
                "seed_entropy": [seeds.TEST_MAPS, i],
                "starts_yx": starts.tolist(),
                "sha256_pgm": hashlib.sha256((out / f"{name}.pgm").read_bytes()).hexdigest(),
            }
        )
    manifest = {
        "version": out.name,
        "generator": {
            "grid_size": cfg.grid_size,
            "obstacle_density": cfg.obstacle_density,
            "map_family": cfg.map_family,
            "start_placement": cfg.start_placement,
            "num_agents": cfg.num_agents,
            "cell_size": cfg.cell_size,
        },
        "maps": entries,
    }
    atomic_write_json(out / "manifest.json", manifest)
    return out


def load_testset(directory: str | Path | None = None, limit: int | None = None) -> list[MapCase]:
    """The test maps of a manifest folder (default: the shipped set), checksums verified."""
    directory = Path(directory) if directory is not None else testset_dir()
    manifest_path = directory / "manifest.json"
    try:
        manifest = json.loads(manifest_path.read_text())
    except FileNotFoundError:
        raise MapFileError(f"{manifest_path}: no manifest") from None
    except json.JSONDecodeError as exc:
        raise MapFileError(f"{manifest_path}: not valid JSON ({exc})") from None
    cases = []
    for entry in manifest["maps"][:limit]:
        pgm = (directory / entry["yaml"]).with_suffix(".pgm")
        digest = hashlib.sha256(pgm.read_bytes()).hexdigest() if pgm.exists() else None
        if digest != entry["sha256_pgm"]:
            raise MapFileError(f"{pgm}: checksum differs from {manifest_path}; the test set was changed")
        grid = read_map_yaml(directory / entry["yaml"]).grid
        starts = check_starts(grid, np.array(entry["starts_yx"]), len(entry["starts_yx"]))
        cases.append(MapCase(entry["name"], grid, starts))
    return cases


def load_map_dir(directory: str | Path, num_agents: int, cfg: EnvConfig, seed: int = 0,
                 report: Callable[[str], None] = lambda _line: None) -> list[MapCase]:
    """Every map_server YAML in a folder, each the world at cfg.cell_size (`maps.read_map_yaml`: resampled,
    unknown cells as walls, the largest free region; `report` gets a line for each such step). With a manifest
    its starts are used; otherwise starts are drawn from `seed` and the map's index (stated in the results).
    The maps may differ in size."""
    directory = Path(directory)
    if not directory.is_dir():
        raise MapFileError(f"{directory}: not a folder")
    if (directory / "manifest.json").exists():
        cases = load_testset(directory)
        if cases and len(cases[0].starts) != num_agents:
            raise MapFileError(
                f"{directory}: manifest starts are for {len(cases[0].starts)} agents, config has {num_agents}"
            )
        return cases
    yamls = sorted(directory.glob("*.yaml")) + sorted(directory.glob("*.yml"))
    if not yamls:
        raise MapFileError(f"{directory}: no map_server YAML files")
    cases = []
    for i, path in enumerate(yamls):
        loaded = read_map_yaml(path, cfg.cell_size)
        for note in loaded.notes:
            report(f"{path.name}: {note}")
        grid = loaded.grid
        rng = seeds.map_file_starts_rng(seed, i)
        try:
            starts = sample_starts(rng, grid, num_agents, cfg.start_placement, cfg.comm_cells)
        except ValueError as exc:
            raise MapFileError(f"{path}: {exc}") from None
        cases.append(MapCase(path.stem, grid, starts))
    return cases
