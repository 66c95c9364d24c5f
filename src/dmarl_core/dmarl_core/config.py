"""Typed, validated configuration of the exploration world (defaults are the paper's, Sec. III-A)."""

from __future__ import annotations

import ast
import dataclasses
import inspect
import math
import textwrap
import typing
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import cache
from typing import Any

MAP_FAMILIES = ("rect", "rooms")
MAX_MAP_CELLS = 1000 * 1000  # a larger map would need hours per run and gigabytes of metrics
MAX_MAP_PIXELS = 10**8  # a map_server image as large as real ones (9 km² at 0.3 m); read as a memory map
START_PLACEMENTS = ("uniform", "clustered")
REWARD_CASES = (1, 2, 3, 4, 5)  # the paper's four, then our team reward (rewards.team_reward)
EVAL_HORIZON = 1000  # steps before an evaluation run counts as failed (DESIGN.md: 1000 is a sound default)
GAIN_WEIGHT = 0.5  # the minpos-gain rule (baseline and frontier candidate): steps of path one unknown cell is worth


class ConfigError(ValueError):
    """A configuration value is out of range or of the wrong kind; the message names it."""


@dataclass(frozen=True)
class RewardConstants:
    """Reward constants of Sec. III-A."""

    r_rep: float = -1.0
    """penalty for remaining stationary without communicating (r*_rep)"""
    r_bou: float = -1.0
    """penalty for occupying a cell near the arena boundary (r*_bou)"""
    r_col: float = -10.0
    """reward of a step whose move collided (r*_col); replaces the other terms"""
    r_ndi: float = 0.2
    """amount subtracted when the exploration reward is below r_exp (r*_ndi)"""
    r_exp: float = 0.3
    """exploration-reward threshold below which r_ndi applies (r*_exp)"""
    r_step: float = 0.1
    """case 5 (ours): what every step costs each agent until the team reaches the target coverage"""


@dataclass(frozen=True)
class EnvConfig:
    """The world. Every field is validated when the config is created."""

    grid_size: int = 50
    """n: the arena is n x n cells (generated maps); loaded maps bring their own shape"""
    cell_size: float = 0.5
    """l: side of one cell in metres"""
    detection_range: float = 1.0
    """r_d: sensing padding in metres; the agent senses a (2 r_d/l + 1)^2 square"""
    comm_range: float = 5.0
    """r_c: direct-link radius in metres (euclidean, cell centre to cell centre)"""
    num_agents: int = 4
    """number of agents"""
    obstacle_density: float = 0.2
    """target share of occupied cells for generated maps"""
    map_family: str = "rect"
    """generator family: 'rect' (random rectangles, as the paper's figures) or 'rooms'"""
    start_placement: str = "uniform"
    """'uniform' (distinct free cells anywhere) or 'clustered' (all within r_c of one cell)"""
    reward_case: int = 4
    """study case of Sec. II-F: 1 (Eq. 10), 2 (Eq. 11), 3 (Eq. 13), 4 (Eq. 15); 5: our team reward (the team's
    new cells, minus r_step a step; docs/semantics.md)"""
    horizon: int = 200
    """truncation after this many steps (T = 200 in training; evaluation uses 1000)"""
    coverage_target: float = 0.9
    """termination when this share of free cells is known to the team"""
    comm_without_gain_is_stay: bool = True
    """a comm whose cluster adds nothing to the agent's map counts as remaining stationary (r_rep)"""
    rewards: RewardConstants = field(default_factory=RewardConstants)
    """reward constants"""

    def __post_init__(self) -> None:
        _check_int("grid_size", self.grid_size, low=5)
        if self.grid_size**2 > MAX_MAP_CELLS:  # checked before any array of that size is allocated
            raise ConfigError(f"grid_size must be at most {math.isqrt(MAX_MAP_CELLS)} (a map of at most "
                              f"{MAX_MAP_CELLS} cells), got {self.grid_size}")
        _check_positive("cell_size", self.cell_size)
        _check_positive("detection_range", self.detection_range)
        _check_positive("comm_range", self.comm_range)
        _check_int("num_agents", self.num_agents, low=1)
        _check_int("horizon", self.horizon, low=1)
        ratio = self.detection_range / self.cell_size
        if abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError(
                f"detection_range / cell_size must be a whole number of cells, got "
                f"{self.detection_range} / {self.cell_size} = {ratio:g}"
            )
        if not 0.0 <= self.obstacle_density < 0.9:
            raise ConfigError(f"obstacle_density must be in [0, 0.9), got {self.obstacle_density!r}")
        if self.map_family not in MAP_FAMILIES:
            raise ConfigError(f"map_family must be one of {MAP_FAMILIES}, got {self.map_family!r}")
        if self.start_placement not in START_PLACEMENTS:
            raise ConfigError(
                f"start_placement must be one of {START_PLACEMENTS}, got {self.start_placement!r}"
            )
        if self.reward_case not in REWARD_CASES or isinstance(self.reward_case, bool):
            raise ConfigError(f"reward_case must be one of {REWARD_CASES}, got {self.reward_case!r}")
        if not 0.0 < self.coverage_target <= 1.0:
            raise ConfigError(f"coverage_target must be in (0, 1], got {self.coverage_target!r}")
        if self.num_agents > self.grid_size * self.grid_size:
            raise ConfigError(
                f"num_agents={self.num_agents} exceeds the {self.grid_size}x{self.grid_size} cells of the grid"
            )

    @property
    def sense_pad(self) -> int:
        """r_d / l: half-width of the sensing window in cells."""
        return int(round(self.detection_range / self.cell_size))

    @property
    def comm_cells(self) -> float:
        """r_c / l: communication radius in cells."""
        return self.comm_range / self.cell_size

    @property
    def e_max(self) -> int:
        """Eq. 8: the most cells one step can reveal, 4 r_d/l + 1."""
        return 4 * self.sense_pad + 1

    def replace(self, **changes: Any) -> EnvConfig:
        """A copy with some fields changed (validated again)."""
        if "rewards" in changes and isinstance(changes["rewards"], dict):
            changes["rewards"] = RewardConstants(**changes["rewards"])
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EnvConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"unknown config keys: {unknown}")
        data = dict(data)
        if isinstance(data.get("rewards"), dict):
            rkeys = {f.name for f in dataclasses.fields(RewardConstants)}
            bad = sorted(set(data["rewards"]) - rkeys)
            if bad:
                raise ConfigError(f"unknown reward constants: {bad}")
            data["rewards"] = RewardConstants(**data["rewards"])
        return cls(**data)


def _check_int(name: str, value: Any, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{name} must be an integer, got {value!r}")
    if value < low:
        raise ConfigError(f"{name} must be >= {low}, got {value}")


def _check_positive(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{name} must be a finite number, got {value!r}")
    if value <= 0:
        raise ConfigError(f"{name} must be positive, got {value}")


@cache
def field_docs(cls: type) -> dict[str, str]:
    """{field: the string literal right after its annotation} from the class source."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs = {}
    for node, nxt in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant) and isinstance(nxt.value.value, str)):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def config_leaves(cls: type, default: Any = None, path: tuple[str, ...] = ()) -> Iterator[tuple]:
    """(path, type, default, help) of every non-dataclass field of a config dataclass, depth first; the help is
    the docstring written under the field. Used for command-line flags and ROS parameters alike."""
    default = cls() if default is None else default
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        value = getattr(default, f.name)
        if dataclasses.is_dataclass(hints[f.name]):
            yield from config_leaves(hints[f.name], value, (*path, f.name))
        else:
            yield (*path, f.name), hints[f.name], value, docs.get(f.name, "")


def config_from_leaves(cls: type, values: dict[tuple[str, ...], Any], path: tuple[str, ...] = ()) -> Any:
    """The `cls` instance whose leaf fields (paths as `config_leaves` gives them) take `values`; nested
    dataclasses are built and validated on the way."""
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        sub = (*path, f.name)
        kwargs[f.name] = (config_from_leaves(hints[f.name], values, sub) if dataclasses.is_dataclass(hints[f.name])
                          else values[sub])
    return cls(**kwargs)
