"""Config dataclasses <-> ROS parameters: each field becomes a declared parameter with its docstring.

A node calls `declare_config(node, SimConfig)` and gets a validated config built from the parameters
(defaults, --ros-args -p overrides, --params-file YAML). An invalid value is a ValueError naming the
field, raised while the node is built (main_for turns it into a one-line error).
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

from rcl_interfaces.msg import ParameterDescriptor

from visirl_compute.configs import field_docs, from_mapping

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


def warn_unknown_overrides(node) -> list[str]:
    """Log (once) parameter overrides that name no declared parameter, e.g. a typo in -p or a YAML file."""
    declared = set(node._parameters)  # rclpy keeps declared parameters here
    unknown = sorted(n for n in getattr(node, "_parameter_overrides", {}) if n not in declared)
    if unknown:
        node.get_logger().warning(f"ignoring unknown parameter(s): {', '.join(unknown)}")
    return unknown


def freeze_parameters(node) -> None:
    """Reject parameter changes after start-up with a reason (the config is built once, at start-up)."""
    from rcl_interfaces.msg import SetParametersResult

    def refuse(params):
        names = ", ".join(p.name for p in params)
        node.get_logger().warning(f"refused to change {names}: parameters are read at start-up; restart the node")
        return SetParametersResult(successful=False, reason="parameters are read at start-up; restart the node")

    node.add_on_set_parameters_callback(refuse)


def tunable_parameters(node, names, apply) -> None:
    """Accept run-time changes of the parameters in `names` (`./visirl param set`): `apply({name: value})` takes
    them (raising ValueError to refuse, its message the reason); any other parameter is refused as by
    `freeze_parameters`."""
    from rcl_interfaces.msg import SetParametersResult

    names = set(names)

    def on_set(params):
        fixed = sorted(p.name for p in params if p.name not in names)
        if fixed:
            why = (f"{', '.join(fixed)}: read at start-up (restart the node); changeable while running: "
                   f"{', '.join(sorted(names))}")
            node.get_logger().warning(f"refused to change {why}")
            return SetParametersResult(successful=False, reason=why)
        try:
            apply({p.name: p.value for p in params})
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        node.get_logger().info("set " + ", ".join(f"{p.name}={p.value}" for p in params))
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
