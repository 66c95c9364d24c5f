"""Command-line flags generated from config dataclasses: each field once, with its default and the docstring
written under it as help. Nested dataclasses (TrainConfig.env, EnvConfig.rewards) are flattened, so
`TrainConfig.env.reward_case` is `--reward-case`; a flat name that two levels share is an error at start-up."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import textwrap
import typing
from functools import cache
from typing import Any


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


def _leaves(cls: type, default: Any, path: tuple[str, ...] = ()):
    """(path, type, default, help) of every non-dataclass field, depth first."""
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        value = getattr(default, f.name)
        if dataclasses.is_dataclass(hints[f.name]):
            yield from _leaves(hints[f.name], value, (*path, f.name))
        else:
            yield (*path, f.name), hints[f.name], value, docs.get(f.name, "")


def add_config_arguments(parser: argparse.ArgumentParser, cls: type,
                         aliases: dict[str, list[str]] | None = None) -> None:
    """One flag per leaf field of `cls` (defaults from `cls()`); `aliases` maps a field name to extra flags."""
    aliases = aliases or {}
    seen: dict[str, tuple[str, ...]] = {}
    for path, kind, default, doc in _leaves(cls, cls()):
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

    def build(kind: type, path: tuple[str, ...]) -> Any:
        hints = typing.get_type_hints(kind)
        values = {}
        for f in dataclasses.fields(kind):
            sub = (*path, f.name)
            if dataclasses.is_dataclass(hints[f.name]):
                values[f.name] = build(hints[f.name], sub)
            else:
                values[f.name] = getattr(args, "cfg__" + "__".join(sub))
        return kind(**values)

    return build(cls, ())
