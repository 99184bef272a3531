"""The one `--ros-args` encoder (no rclpy): parameters as `-p name:=value`, with the value written so that
rcl's YAML parser reads back what was meant (an empty or YAML-like string quoted, a list of numbers all floats
when any is), plus the node's name, namespace, parameter files and remaps for launch files."""

from __future__ import annotations

from typing import Mapping, Sequence

_YAML_SPECIAL = ",[]:{}#"


def param_text(v) -> str:
    """A parameter value as rcl parses `-p name:=<text>`: true / false, numbers, [a,b] lists; strings that would
    read as something else (empty, padded, or with YAML punctuation) in single quotes."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        floats = any(isinstance(x, float) for x in v)
        return "[" + ",".join(param_text(float(x) if floats and isinstance(x, int) and not isinstance(x, bool)
                                         else x) for x in v) + "]"
    if isinstance(v, str) and (v == "" or v.strip() != v or any(c in v for c in _YAML_SPECIAL)):
        return "'" + v.replace("'", "''") + "'"
    return str(v)


def ros_args(params: Mapping[str, object]) -> list[str]:
    """['--ros-args', '-p', 'name:=value', ...] for a dict of parameters."""
    out = ["--ros-args"]
    for k, v in params.items():
        out += ["-p", f"{k}:={param_text(v)}"]
    return out


def node_ros_args(name: str, namespace: str, params: Mapping, files: Sequence[str],
                  remaps: Sequence[tuple[str, str]]) -> list[str]:
    """The `--ros-args ...` of a node: its name, namespace, parameters files, then parameters, then remaps."""
    out = ["--ros-args", "-r", f"__node:={name}"]
    if namespace:
        out += ["-r", f"__ns:={namespace if namespace.startswith('/') else '/' + namespace}"]
    for f in files:
        out += ["--params-file", f]
    out += ros_args(params)[1:]
    for a, b in remaps:
        out += ["-r", f"{a}:={b}"]
    return out
