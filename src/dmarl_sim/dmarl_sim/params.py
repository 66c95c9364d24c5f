"""ROS parameters of the nodes: typed, with defaults and descriptions, declared from the config dataclasses
(an EnvConfig field `reward_case` is the parameter `reward_case`, `rewards.r_col` is `rewards.r_col`) or
one by one; values are checked here so a bad one is named before anything starts."""

from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.node import Node

from .config import config_from_leaves, config_leaves

_TYPES = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
          float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}


def declare(node: Node, name: str, default: Any, description: str) -> Any:
    """Declare one typed parameter and return its value (an int given where a double is declared is accepted)."""
    kind = type(default)
    descriptor = ParameterDescriptor(description=description, type=_TYPES[kind],
                                     dynamic_typing=kind is float)  # 5 means 5.0 for a double
    value = node.declare_parameter(name, default, descriptor).value
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise ValueError(f"parameter {name} must be a {kind.__name__}, got {value!r}")
    return value


def declare_config(node: Node, cls: type, default: Any = None) -> Any:
    """Declare every leaf field of config dataclass `cls` as a parameter; return the config they give."""
    values = {path: declare(node, ".".join(path), value, doc)
              for path, _kind, value, doc in config_leaves(cls, default)}
    return config_from_leaves(cls, values)
