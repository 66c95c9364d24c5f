"""Recipes: a shipped model's training settings as a file (recipes/<model>.toml), in TrainConfig's sections
(`[env]` with `[env.rewards]`, `[run]`, `[policy]`, `[frontier]`, `[happo]`, `[es]`); what a section leaves out
keeps its default. `dmarl train --recipe NAME [--seed S] [--out DIR]` trains it. Every key is checked against the
field it sets: an unknown section or key, or a value of the wrong kind, is an error that names it."""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

from .train_config import TrainConfig

SOURCE_RECIPES = Path(__file__).resolve().parents[3] / "recipes"  # a source checkout's recipes/
PACKAGE = "dmarl_train"  # a colcon install puts them in share/dmarl_train/recipes


class RecipeError(ValueError):
    """A recipe that cannot be read or that does not describe a TrainConfig; the message names the key."""


def recipe_roots() -> list[Path]:
    """Where a recipe named without a path is looked up: the installed package's share folder, then recipes/."""
    roots = []
    try:
        from ament_index_python.packages import get_package_share_directory

        roots.append(Path(get_package_share_directory(PACKAGE)) / "recipes")
    except (ImportError, LookupError, OSError, ValueError):
        pass  # not installed in a sourced ament prefix
    return [*roots, SOURCE_RECIPES]


def recipe_names() -> list[str]:
    return sorted({p.stem for root in recipe_roots() if root.is_dir() for p in root.glob("*.toml")})


def find_recipe(spec: str | Path) -> Path:
    """A recipe file: a path to a .toml file, or the name of a shipped recipe (`case5_mates`)."""
    path = Path(spec)
    if path.suffix == ".toml":
        if not path.is_file():
            raise RecipeError(f"--recipe {spec}: no such file")
        return path
    for root in recipe_roots():
        if (root / f"{spec}.toml").is_file():
            return root / f"{spec}.toml"
    raise RecipeError(f"--recipe {spec}: no such recipe (shipped: {', '.join(recipe_names()) or 'none'})")


def load_recipe(spec: str | Path) -> TrainConfig:
    """The TrainConfig a recipe describes (validated)."""
    path = find_recipe(spec)
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise RecipeError(f"{path}: not valid TOML ({exc})") from None
    config = build(TrainConfig, data, path.name)
    try:
        config.validate()
    except ValueError as exc:
        raise RecipeError(f"{path}: {exc}") from None
    return config


def build(cls: type, table: dict[str, Any], where: str) -> Any:
    """An instance of the config dataclass `cls` from a TOML table: sub-tables for nested dataclasses."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - names)
    if unknown:
        raise RecipeError(f"{where}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(names))})")
    values = {}
    for name, value in table.items():
        kind = hints[name]
        key = f"{where}: {name}" if where.endswith(".toml") else f"{where}.{name}"
        if isinstance(kind, type) and dataclasses.is_dataclass(kind):
            if not isinstance(value, dict):
                raise RecipeError(f"{key} must be a table ([{name}]), got {value!r}")
            values[name] = build(kind, value, key)
        else:
            values[name] = checked(kind, value, key)
    try:
        return cls(**values)
    except ValueError as exc:  # EnvConfig validates itself
        raise RecipeError(f"{where}: {exc}") from None


def checked(kind: Any, value: Any, key: str) -> Any:
    """`value` as the field type `kind` takes it (an integer for a float, a list for a tuple), else RecipeError."""
    if get_origin(kind) is Literal:
        if value not in get_args(kind):
            raise RecipeError(f"{key} must be one of {', '.join(map(repr, get_args(kind)))}, got {value!r}")
        return value
    if get_origin(kind) is tuple:
        item = get_args(kind)[0]
        if not isinstance(value, list):
            raise RecipeError(f"{key} must be a list, got {value!r}")
        return tuple(checked(item, v, key) for v in value)
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if kind in (int, float, str, bool) and (type(value) is not kind):
        raise RecipeError(f"{key} must be a {kind.__name__}, got {value!r}")
    return value
