"""Launch files in the ROS 2 YAML launch format, the subset visirl uses (plain Python, no rclpy, no launch_ros).

    launch:
    - arg: {name: run, default: runs/pipeline, description: "..."}
    - node:
        pkg: visirl_sim
        exec: sim_node
        name: sim_node            # optional: renames the node (-r __node:=)
        namespace: /robot         # optional (-r __ns:=)
        respawn: true             # optional: restart it when it exits (respawn_delay s later, default 1)
        if: $(var live)           # optional; `unless:` too
        param:
        - {name: mode, value: realtime}
        - {from: $(var run)/live/params.yaml}   # a ROS 2 parameters file (--params-file)
        remap:
        - {from: /joint_commands, to: /arm/joint_commands}
        args: "--extra --flags"   # optional, before --ros-args
    - executable: {cmd: "python -m something", name: recorder, if: $(var record)}

Substitutions in any string: $(var NAME), $(env NAME) / $(env NAME DEFAULT), $(dirname) (the launch file's folder),
$(find-pkg-share PKG) (`<prefix>/share/PKG` from the ament index). Unknown keys are errors that name them, so a
typo does not silently drop a node's setting.
"""

from __future__ import annotations

import dataclasses
import os
import re
import shlex
from pathlib import Path
from typing import Callable, Mapping

import yaml

from visirl_ros.ros_args import node_ros_args


class LaunchFileError(ValueError):
    """A launch file that cannot be read or uses what this runner does not support (the message names the file)."""


@dataclasses.dataclass
class Arg:
    name: str
    default: str | None
    description: str = ""


@dataclasses.dataclass
class Process:
    """One process to start: a workspace node (pkg/exec) or a plain command (cmd)."""

    name: str
    cmd: list[str]
    pkg: str = ""
    exec: str = ""
    respawn: bool = False
    respawn_delay: float = 1.0
    params: dict = dataclasses.field(default_factory=dict)
    param_files: list[str] = dataclasses.field(default_factory=list)
    remaps: list[tuple[str, str]] = dataclasses.field(default_factory=list)
    namespace: str = ""

    @property
    def is_node(self) -> bool:
        return bool(self.pkg)


@dataclasses.dataclass
class LaunchDescription:
    path: Path
    args: list[Arg]
    processes: list[Process]


NODE_KEYS = {"pkg", "exec", "name", "namespace", "param", "remap", "respawn", "respawn_delay", "if", "unless",
             "args", "output", "ros_args"}
EXEC_KEYS = {"cmd", "name", "respawn", "respawn_delay", "if", "unless", "output"}
_SUB = re.compile(r"\$\(([a-z-]+)((?:\s+[^)\s]+)*)\s*\)")


def _truthy(value, where: str) -> bool:
    text = str(value).strip().lower()
    if text in ("true", "1", "yes", "on"):
        return True
    if text in ("false", "0", "no", "off", ""):
        return False
    raise LaunchFileError(f"{where}: expected true or false, got {value!r}")


def substitute(text: str, variables: Mapping[str, str], dirname: Path, where: str,
               find_share: Callable[[str], str] | None = None) -> str:
    """`text` with every $(...) substitution replaced (see the module docstring)."""

    def one(m: re.Match) -> str:
        kind, rest = m.group(1), m.group(2).split()
        if kind == "var" and len(rest) == 1:
            if rest[0] not in variables:
                raise LaunchFileError(f"{where}: $(var {rest[0]}): no such argument (declare it with `- arg:`)")
            return str(variables[rest[0]])
        if kind == "env" and len(rest) in (1, 2):
            value = os.environ.get(rest[0], rest[1] if len(rest) == 2 else None)
            if value is None:
                raise LaunchFileError(f"{where}: $(env {rest[0]}): not set and no default")
            return value
        if kind == "dirname" and not rest:
            return str(dirname)
        if kind == "find-pkg-share" and len(rest) == 1:
            if find_share is None:
                from ament_index_python.packages import get_package_share_directory as find_share_dir

                return find_share_dir(rest[0])
            return find_share(rest[0])
        raise LaunchFileError(f"{where}: unsupported substitution {m.group(0)!r} "
                              "(supported: $(var NAME), $(env NAME [DEFAULT]), $(dirname), $(find-pkg-share PKG))")

    return _SUB.sub(one, text)


def _value(v, sub: Callable[[str], str]):
    """A parameter value after substitution; strings that read as YAML scalars become them ('true' -> True)."""
    if isinstance(v, list):
        return [_value(x, sub) for x in v]
    if isinstance(v, str):
        text = sub(v)
        try:
            parsed = yaml.safe_load(text) if text else ""
        except yaml.YAMLError:
            return text
        return parsed if isinstance(parsed, (bool, int, float, list)) else text
    return v


def load_launch_file(path: Path, overrides: Mapping[str, str] | None = None,
                     find_share: Callable[[str], str] | None = None,
                     executable: Callable[[str, str], str] | None = None,
                     args_only: bool = False) -> LaunchDescription:
    """Parse a YAML launch file with `overrides` (name -> value, as `name:=value` on the command line).
    args_only: only the declared arguments (no process is resolved, no file checked: `launch --show-args`)."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise LaunchFileError(f"{path}: no such launch file") from None
    except (OSError, yaml.YAMLError) as exc:
        raise LaunchFileError(f"{path}: not a readable YAML launch file ({str(exc).splitlines()[0]})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("launch"), list):
        raise LaunchFileError(f"{path}: a launch file is a mapping with a `launch:` list")
    overrides = dict(overrides or {})
    variables: dict[str, str] = {}
    args: list[Arg] = []
    processes: list[Process] = []
    if executable is None:
        from visirl_ros.processes import executable
    for i, entry in enumerate(doc["launch"]):
        where = f"{path}: launch[{i}]"
        if not isinstance(entry, dict) or len(entry) != 1:
            raise LaunchFileError(f"{where}: each entry is one of `arg`, `node`, `executable`")
        (kind, body), = entry.items()
        if not isinstance(body, dict):
            raise LaunchFileError(f"{where}: `{kind}` takes a mapping")

        def sub(text, where=where) -> str:
            return substitute(str(text), variables, path.parent.resolve(), where, find_share)

        if kind == "arg":
            unknown = set(body) - {"name", "default", "description"}
            if unknown or "name" not in body:
                raise LaunchFileError(f"{where}: arg takes name, default, description (got {', '.join(sorted(body))})")
            name = str(body["name"])
            default = None if body.get("default") is None else sub(body["default"])
            args.append(Arg(name, default, str(body.get("description", ""))))
            if name in overrides:
                variables[name] = overrides.pop(name)
            elif default is not None:
                variables[name] = default
            elif not args_only:
                raise LaunchFileError(f"{path}: argument '{name}' has no default: give it as {name}:=VALUE")
            continue
        if args_only:
            continue
        keys = NODE_KEYS if kind == "node" else EXEC_KEYS if kind == "executable" else None
        if keys is None:
            raise LaunchFileError(f"{where}: unsupported entry `{kind}` (supported: arg, node, executable)")
        unknown = set(body) - keys
        if unknown:
            raise LaunchFileError(f"{where}: {kind}: unknown key(s) {', '.join(sorted(unknown))} "
                                  f"(supported: {', '.join(sorted(keys))})")
        if "if" in body and not _truthy(sub(body["if"]), f"{where}: if"):
            continue
        if "unless" in body and _truthy(sub(body["unless"]), f"{where}: unless"):
            continue
        respawn = _truthy(sub(body.get("respawn", "false")), f"{where}: respawn")
        delay = float(sub(body.get("respawn_delay", 1.0)))
        if kind == "executable":
            if "cmd" not in body:
                raise LaunchFileError(f"{where}: executable needs `cmd`")
            cmd = shlex.split(sub(body["cmd"]))
            processes.append(Process(str(body.get("name") or Path(cmd[0]).name), cmd, respawn=respawn,
                                     respawn_delay=delay))
            continue
        if "pkg" not in body or "exec" not in body:
            raise LaunchFileError(f"{where}: node needs `pkg` and `exec`")
        pkg, exe = sub(body["pkg"]), sub(body["exec"])
        name = sub(body.get("name", exe))
        namespace = sub(body.get("namespace", ""))
        params: dict = {}
        files: list[str] = []
        for j, p in enumerate(body.get("param") or []):
            if not isinstance(p, dict) or not ({"name", "value"} == set(p) or {"from"} == set(p)):
                raise LaunchFileError(f"{where}: param[{j}]: either {{name, value}} or {{from: FILE}}")
            if "from" in p:
                f = Path(sub(p["from"]))
                if not f.is_file():
                    raise LaunchFileError(f"{where}: param[{j}]: parameters file {f} does not exist")
                files.append(str(f))
            else:
                params[str(p["name"])] = _value(p["value"], sub)
        remaps = []
        for j, r in enumerate(body.get("remap") or []):
            if not isinstance(r, dict) or set(r) != {"from", "to"}:
                raise LaunchFileError(f"{where}: remap[{j}]: {{from: TOPIC, to: TOPIC}}")
            remaps.append((sub(r["from"]), sub(r["to"])))
        try:
            exe_path = executable(pkg, exe)
        except Exception:  # noqa: BLE001  (PackageNotFoundError and friends: one line)
            raise LaunchFileError(f"{where}: no package '{pkg}' in the workspace (is it built?)") from None
        if not Path(exe_path).exists():
            raise LaunchFileError(f"{where}: package '{pkg}' has no executable '{exe}'")
        cmd = [exe_path, *shlex.split(sub(body.get("args", ""))), *node_ros_args(name, namespace, params, files, remaps)]
        processes.append(Process(name, cmd, pkg, exe, respawn, delay, params, files, remaps, namespace))
    if overrides:
        known = ", ".join(a.name for a in args) or "none"
        raise LaunchFileError(f"{path}: unknown argument(s) {', '.join(sorted(overrides))} (it declares: {known})")
    names = [p.name for p in processes]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise LaunchFileError(f"{path}: two processes named {', '.join(dup)} (give each node its own `name`)")
    return LaunchDescription(path, args, processes)
