"""Command-line flags generated from config dataclasses: each field once, with its default and the docstring
written under it as help. Nested dataclasses (TrainConfig.env, EnvConfig.rewards) are flattened, so
`TrainConfig.env.reward_case` is `--reward-case`; a flat name that two levels share is an error at start-up."""

from __future__ import annotations

import argparse
from typing import Any

from dmarl_core.config import config_from_leaves, config_leaves


def add_config_arguments(parser: argparse.ArgumentParser, cls: type,
                         aliases: dict[str, list[str]] | None = None) -> None:
    """One flag per leaf field of `cls` (defaults from `cls()`); `aliases` maps a field name to extra flags."""
    aliases = aliases or {}
    seen: dict[str, tuple[str, ...]] = {}
    for path, kind, default, doc in config_leaves(cls):
        name = path[-1]
        if name in seen:
            raise ValueError(f"config field {'.'.join(path)} and {'.'.join(seen[name])} would share --{name}")
        seen[name] = path
        flags = ["--" + name.replace("_", "-"), *aliases.get(name, [])]
        dest = "cfg__" + "__".join(path)
        text = f"{doc} (default: {default})"
        if kind is bool:
            parser.add_argument(*flags, dest=dest, action=argparse.BooleanOptionalAction, default=default, help=text)
        elif kind in (int, float, str):
            parser.add_argument(*flags, dest=dest, type=kind, default=default, help=text, metavar=kind.__name__.upper())
        else:
            raise TypeError(f"config field {'.'.join(path)} has type {kind}, which has no command-line form")


def config_from_args(cls: type, args: argparse.Namespace) -> Any:
    """The `cls` instance the flags of `add_config_arguments` describe (nested dataclasses built and validated)."""
    values = {path: getattr(args, "cfg__" + "__".join(path)) for path, *_ in config_leaves(cls)}
    return config_from_leaves(cls, values)
