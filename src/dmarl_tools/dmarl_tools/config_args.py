"""Command-line flags generated from config dataclasses: each field once, with its default and the docstring
written under it as help. Nested dataclasses (TrainConfig.env, TrainConfig.happo, EnvConfig.rewards) are flattened,
so `TrainConfig.env.reward_case` is `--reward-case`; a section whose class sets FLAG_PREFIX puts it before its
fields' names (`TrainConfig.es.pairs` is `--es-pairs`); a flag that two fields would share is an error at start-up.
A Literal field takes one of its values; a tuple field takes comma-separated values."""

from __future__ import annotations

import argparse
import typing
from typing import Any, Literal, get_args, get_origin

from dmarl_core.config import config_from_leaves, config_leaves


def flag_name(cls: type, path: tuple[str, ...]) -> str:
    """The flag of the leaf field at `path` of `cls`: its name after the FLAG_PREFIX of every section on the way."""
    prefix = ""
    for part in path[:-1]:
        cls = typing.get_type_hints(cls)[part]
        prefix += getattr(cls, "FLAG_PREFIX", "")
    return "--" + (prefix + path[-1]).replace("_", "-")


def comma_separated(item: type):
    """An argparse type: 'a,b,c' as a tuple of `item` (the empty string: the empty tuple)."""

    def parse(text: str) -> tuple:
        try:
            return tuple(item(v.strip()) for v in text.split(",") if v.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected comma-separated {item.__name__} values, got {text!r}") from None

    parse.__name__ = f"comma-separated {item.__name__}"
    return parse


def add_config_arguments(parser: argparse.ArgumentParser, cls: type,
                         aliases: dict[str, list[str]] | None = None) -> None:
    """One flag per leaf field of `cls` (defaults from `cls()`); `aliases` maps a field name to extra flags."""
    aliases = aliases or {}
    seen: dict[str, tuple[str, ...]] = {}
    for path, kind, default, doc in config_leaves(cls):
        flag = flag_name(cls, path)
        if flag in seen:
            raise ValueError(f"config field {'.'.join(path)} and {'.'.join(seen[flag])} would share {flag}")
        seen[flag] = path
        flags = [flag, *aliases.get(path[-1], [])]
        dest = "cfg__" + "__".join(path)
        shown = ",".join(map(str, default)) if isinstance(default, tuple) else default
        text = f"{doc} (default: {shown})"
        if kind is bool:
            parser.add_argument(*flags, dest=dest, action=argparse.BooleanOptionalAction, default=default, help=text)
        elif kind in (int, float, str):
            parser.add_argument(*flags, dest=dest, type=kind, default=default, help=text, metavar=kind.__name__.upper())
        elif get_origin(kind) is Literal:
            parser.add_argument(*flags, dest=dest, choices=get_args(kind), default=default, help=text)
        elif get_origin(kind) is tuple and get_args(kind)[1:] == (Ellipsis,):
            item = get_args(kind)[0]
            parser.add_argument(*flags, dest=dest, type=comma_separated(item), default=default, help=text,
                                metavar=item.__name__.upper() + ",...")
        else:
            raise TypeError(f"config field {'.'.join(path)} has type {kind}, which has no command-line form")


def config_from_args(cls: type, args: argparse.Namespace) -> Any:
    """The `cls` instance the flags of `add_config_arguments` describe (nested dataclasses built and validated)."""
    values = {path: getattr(args, "cfg__" + "__".join(path)) for path, *_ in config_leaves(cls)}
    return config_from_leaves(cls, values)
