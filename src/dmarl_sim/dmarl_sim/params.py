"""ROS parameters of the nodes: typed, with defaults and descriptions, declared from the config dataclasses
(an EnvConfig field `reward_case` is the parameter `reward_case`, `rewards.r_col` is `rewards.r_col`) or
one by one; values are checked here so a bad one is named before anything starts."""

from __future__ import annotations

import math
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.exceptions import ParameterException
from rclpy.node import Node

from .config import config_from_leaves, config_leaves

_KINDS = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}
_TYPES = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
          float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}


def declare(node: Node, name: str, default: Any, description: str, positive: bool = False) -> Any:
    """Declare one typed parameter and return its value (an int given where a double is declared is accepted).
    A value of the wrong type, a float that is not finite, or (`positive`) one that is not above 0 raises
    ValueError naming the parameter, never rclpy's own exception."""
    kind = type(default)
    descriptor = ParameterDescriptor(description=description, type=_TYPES[kind],
                                     dynamic_typing=kind is float)  # 5 means 5.0 for a double
    try:
        value = node.declare_parameter(name, default, descriptor).value
    except ParameterException as exc:
        raise ValueError(f"parameter {name} must be {_KINDS[kind]} ({exc})") from None
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise ValueError(f"parameter {name} must be {_KINDS[kind]}, got {value!r}")
    if kind is float and not math.isfinite(value):
        raise ValueError(f"parameter {name} must be a finite number, got {value!r}")
    if positive and not value > 0:
        raise ValueError(f"parameter {name} must be > 0, got {value!r}")
    return value


def declare_config(node: Node, cls: type, default: Any = None) -> Any:
    """Declare every leaf field of config dataclass `cls` as a parameter; return the config they give."""
    values = {path: declare(node, ".".join(path), value, doc)
              for path, _kind, value, doc in config_leaves(cls, default)}
    return config_from_leaves(cls, values)
