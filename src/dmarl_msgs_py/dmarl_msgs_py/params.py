"""ROS parameters of the nodes: typed, with defaults and descriptions, declared from the config dataclasses
(an EnvConfig field `reward_case` is the parameter `reward_case`, `rewards.r_col` is `rewards.r_col`) or
one by one; values are checked here so a bad one is named before anything starts."""

from __future__ import annotations

import math
import time
import weakref
from collections.abc import Callable
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.node import Node

from dmarl_core.config import config_from_leaves, config_leaves

_KINDS = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}
_TYPES = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
          float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}


def declare(node: Node, name: str, default: Any, description: str, positive: bool = False,
            on_change: Callable[[Any], None] | None = None) -> Any:
    """Declare one typed parameter and return its value (an int given where a double is declared is accepted).
    A value of the wrong type, a float that is not finite, or (`positive`) one that is not above 0 raises
    ValueError naming the parameter, never rclpy's own exception.

    A start-up parameter is read-only (its descriptor says so, and `set_parameters` on the running node is refused):
    the world, the policy and the seeds are fixed for a run. Only a parameter given `on_change` may change while
    the node runs; a new value is checked the same way and then handed to `on_change`, so it acts."""
    kind = type(default)
    descriptor = ParameterDescriptor(description=description + ("" if on_change else " (read-only)"),
                                     type=_TYPES[kind], read_only=on_change is None,
                                     dynamic_typing=kind is float)  # 5 means 5.0 for a double
    try:
        value = node.declare_parameter(name, default, descriptor).value
    except ParameterException as exc:
        raise ValueError(f"parameter {name} must be {_KINDS[kind]} ({exc})") from None
    value = checked(name, kind, value, positive)
    if on_change is not None:
        _run_time_parameters(node)[name] = (kind, positive, on_change)
    return value


def checked(name: str, kind: type, value: Any, positive: bool = False) -> Any:
    """`value` as a parameter of type `kind`, or ValueError naming what is wrong."""
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise ValueError(f"parameter {name} must be {_KINDS[kind]}, got {value!r}")
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"parameter {name} must be a finite number, got {value!r}")
    if positive and not value > 0:  # type: ignore[operator]  # int or float by now
        raise ValueError(f"parameter {name} must be > 0, got {value!r}")
    return value


_RUN_TIME_TABLES: weakref.WeakKeyDictionary[Node, dict[str, tuple[type, bool, Callable[[Any], None]]]] = (
    weakref.WeakKeyDictionary())
_RUN_TIME_CHANGES: weakref.WeakKeyDictionary[Node, list[dict[str, Any]]] = weakref.WeakKeyDictionary()


def run_time_changes(node: Node) -> list[dict[str, Any]]:
    """Every change of a run-time parameter the node accepted while it ran ({parameter, value, wall_time}): a run
    whose node was changed by anyone (`ros2 param set`, any peer on the domain) says so in its results."""
    return list(_RUN_TIME_CHANGES.get(node, []))


def _run_time_parameters(node: Node) -> dict[str, tuple[type, bool, Callable[[Any], None]]]:
    """The node's parameters that may change while it runs (name -> kind, positive, on_change); the first call
    installs the callback that checks and applies a change."""
    table = _RUN_TIME_TABLES.get(node)
    if table is None:
        table = _RUN_TIME_TABLES[node] = {}  # the node's own: one table per node, gone with it

        def on_set(params) -> SetParametersResult:
            changes = []
            for param in params:
                if param.name not in table:
                    continue  # rclpy refuses read-only ones itself, before this callback
                kind, positive, apply = table[param.name]
                try:
                    changes.append((apply, checked(param.name, kind, param.value, positive)))
                except ValueError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
            record = _RUN_TIME_CHANGES.setdefault(node, [])
            for (apply, value), name in zip(changes, [p.name for p in params if p.name in table], strict=True):
                apply(value)
                record.append({"parameter": name, "value": value, "wall_time": round(time.time(), 3)})
                node.get_logger().warning(f"parameter {name} set to {value!r} while running (recorded in the "
                                          "results; the run is reported as disturbed)")
            return SetParametersResult(successful=True)

        node.add_on_set_parameters_callback(on_set)
    return table


def declare_config(node: Node, cls: type, default: Any = None) -> Any:
    """Declare every leaf field of config dataclass `cls` as a parameter; return the config they give."""
    values = {path: declare(node, ".".join(path), value, doc)
              for path, _kind, value, doc in config_leaves(cls, default)}
    return config_from_leaves(cls, values)
