"""Config dataclasses <-> ROS parameters: each field becomes a declared parameter with its docstring.

A node calls `declare_config(node, SimConfig)` and gets a validated config built from the parameters
(defaults, --ros-args -p overrides, --params-file YAML). An invalid value is a ValueError naming the
field, raised while the node is built (main_for turns it into a one-line error).
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

from rcl_interfaces.msg import ParameterDescriptor

from visirl_tools.configs import field_docs, from_mapping

T = TypeVar("T")


def declare_config(node, cls: type[T], prefix: str = "", exclude: tuple[str, ...] = ()) -> T:
    """Declare one ROS parameter per field of `cls` (named prefix + field) and build the config."""
    docs = field_docs(cls)
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if f.name in exclude:
            continue
        default = f.default
        if isinstance(default, tuple):
            default = [float(v) for v in default] if all(isinstance(v, (int, float)) for v in default) else list(default)
        desc = ParameterDescriptor(description=docs.get(f.name, ""))
        value = node.declare_parameter(prefix + f.name, default, desc).value
        values[f.name] = value
    return from_mapping(cls, values)


def declare(node, name: str, default: Any, description: str) -> Any:
    """Declare one node parameter with a description; returns its value."""
    return node.declare_parameter(name, default, ParameterDescriptor(description=description)).value
