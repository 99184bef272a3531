"""Message types by name, and messages to and from plain Python data (YAML-ready).

What `ros2 topic echo/pub` get from rosidl_runtime_py, which is not available from pip: resolving a type
string such as ``sensor_msgs/msg/Image`` to its class, turning a message into an ordered dict for YAML,
and filling a message from a dict parsed from YAML. No rclpy node is involved.
"""

from __future__ import annotations

import array
import importlib
import re
import time
from typing import Any

import numpy as np

_TYPE_RE = re.compile(r"^([A-Za-z][A-Za-z0-9_]*)/(?:(msg|srv|action)/)?([A-Z][A-Za-z0-9]*)$")


class MessageTypeError(ValueError):
    """An unknown or malformed message type name, or data that does not fit a message."""


def normalize_type(type_name: str) -> str:
    """'std_msgs/String' or 'std_msgs/msg/String' -> 'std_msgs/msg/String'."""
    match = _TYPE_RE.match(type_name.strip())
    if not match:
        raise MessageTypeError(
            f"malformed message type '{type_name}' (expected <package>/msg/<Name>, e.g. std_msgs/msg/String)"
        )
    pkg, kind, name = match.groups()
    return f"{pkg}/{kind or 'msg'}/{name}"


def get_message_class(type_name: str) -> type:
    """Import the Python class of a message type known to the workspace."""
    full = normalize_type(type_name)
    pkg, kind, name = full.split("/")
    try:
        module = importlib.import_module(f"{pkg}.{kind}")
    except ImportError:
        raise MessageTypeError(f"unknown message type '{type_name}': no package '{pkg}' in the workspace") from None
    cls = getattr(module, name, None)
    if cls is None or not hasattr(cls, "get_fields_and_field_types"):
        raise MessageTypeError(f"unknown message type '{type_name}': '{pkg}' has no {kind} '{name}'")
    return cls


def type_name_of(msg_or_cls: Any) -> str:
    """'pkg/msg/Name' of a message instance or class."""
    cls = msg_or_cls if isinstance(msg_or_cls, type) else type(msg_or_cls)
    module = cls.__module__.split(".")  # e.g. sensor_msgs.msg._image
    return f"{module[0]}/{module[1]}/{cls.__name__}"


def is_message(value: Any) -> bool:
    return hasattr(type(value), "get_fields_and_field_types") and hasattr(value, "__slots__")


def message_to_dict(msg: Any, truncate_length: int | None = None, no_arr: bool = False,
                    no_str: bool = False) -> dict[str, Any]:
    """Ordered dict of a message's fields, recursing into nested messages.

    truncate_length: sequences and strings longer than this are cut and end with '...' (as ros2 echo).
    no_arr / no_str: replace arrays / strings by a '<sequence type, length: N>' note.
    """
    out: dict[str, Any] = {}
    for field, ftype in type(msg).get_fields_and_field_types().items():
        out[field] = to_plain(getattr(msg, field), ftype, truncate_length, no_arr, no_str)
    return out


def to_plain(value: Any, ftype: str = "", truncate_length: int | None = None, no_arr: bool = False,
             no_str: bool = False) -> Any:
    """A field value (message, sequence, string, number) as plain YAML-ready Python data."""
    if is_message(value):
        return message_to_dict(value, truncate_length, no_arr, no_str)
    if isinstance(value, (list, tuple, array.array, np.ndarray, bytes, bytearray)):
        n = len(value)
        if no_arr:
            return f"<{ftype}, length: {n}>"
        items = value
        cut = truncate_length is not None and n > truncate_length
        if cut:
            items = value[:truncate_length]
        if isinstance(items, (bytes, bytearray)):
            plain = list(items)
        elif isinstance(items, np.ndarray):
            plain = items.tolist()
        else:
            plain = [to_plain(v, ftype, truncate_length, no_arr, no_str) for v in items]
        if cut:
            plain.append("...")
        return plain
    if isinstance(value, str):
        if no_str:
            return f"<string, length: {len(value)}>"
        if truncate_length is not None and len(value) > truncate_length:
            return value[:truncate_length] + "..."
        return value
    if isinstance(value, np.generic):
        return value.item()
    return value


def get_field(msg: Any, path: str) -> Any:
    """Value at a dotted field path, e.g. 'header.stamp.sec'; raises MessageTypeError naming the field."""
    value = msg
    for part in path.split("."):
        if not part:
            continue
        if not is_message(value) or part not in type(value).get_fields_and_field_types():
            raise MessageTypeError(f"field '{path}' not found in {type_name_of(msg)} (no '{part}')")
        value = getattr(value, part)
    return value


def set_message_fields(msg: Any, values: dict[str, Any] | None, clock_now: float | None = None) -> Any:
    """Fill a message from a dict (as parsed from YAML); returns the message.

    Special values as in `ros2 topic pub`: a builtin_interfaces/Time field given as 'now' gets the
    current time, and a std_msgs/Header given as 'auto' gets the current time and an empty frame.
    """
    if values is None:
        return msg
    if not isinstance(values, dict):
        raise MessageTypeError(f"{type_name_of(msg)} needs a mapping of its fields, got {values!r}")
    fields = type(msg).get_fields_and_field_types()
    now = time.time() if clock_now is None else clock_now
    for name, value in values.items():
        if name not in fields:
            raise MessageTypeError(
                f"{type_name_of(msg)} has no field '{name}' (fields: {', '.join(fields)})"
            )
        current = getattr(msg, name)
        if is_message(current):
            tname = type_name_of(current)
            if tname == "builtin_interfaces/msg/Time" and value == "now":
                current.sec, current.nanosec = int(now), int((now % 1) * 1e9)
            elif tname == "std_msgs/msg/Header" and value == "auto":
                current.stamp.sec, current.stamp.nanosec = int(now), int((now % 1) * 1e9)
                current.frame_id = ""
            else:
                set_message_fields(current, value, now)
            continue
        ftype = fields[name]
        nested = _sequence_element_class(msg, name, ftype)
        try:
            if nested is not None:
                if not isinstance(value, list):
                    raise MessageTypeError(f"field '{name}' of {type_name_of(msg)} needs a list")
                setattr(msg, name, [set_message_fields(nested(), v, now) for v in value])
            else:
                setattr(msg, name, _coerce(value, ftype))
        except (TypeError, ValueError, AssertionError) as exc:
            raise MessageTypeError(
                f"bad value {value!r} for field '{name}' ({ftype}) of {type_name_of(msg)}: {exc}"
            ) from None
    return msg


_INT_RANGES = {
    "int8": (-2**7, 2**7), "uint8": (0, 2**8), "int16": (-2**15, 2**15), "uint16": (0, 2**16),
    "int32": (-2**31, 2**31), "uint32": (0, 2**32), "int64": (-2**63, 2**63), "uint64": (0, 2**64),
    "octet": (0, 2**8), "char": (0, 2**8), "byte": (0, 2**8),
}


def _coerce(value: Any, ftype: str) -> Any:
    """Check and convert a YAML value for a primitive field (or a sequence/array of them).

    The generated setters only check types when ROS_PYTHON_CHECK_FIELDS=1, so we check here: a
    string given for an integer must be an error, not a message that fails later in serialisation.
    """
    match = re.match(r"^(?:sequence<([a-z0-9_]+)(?:, \d+)?>|([a-z0-9_]+)\[\d*\])$", ftype)
    if match:
        inner = match.group(1) or match.group(2)
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"a list is needed for {ftype}")
        return [_coerce(v, inner) for v in value]
    base = re.sub(r"<=?\d+$", "", ftype.replace("string<", "string").rstrip(">"))
    if base in _INT_RANGES:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"an integer is needed for {ftype}")
        lo, hi = _INT_RANGES[base]
        if not lo <= value < hi:
            raise ValueError(f"{value} is out of range for {ftype}")
        return value
    if base in ("float", "double"):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"a number is needed for {ftype}")
        return float(value)
    if base == "boolean":
        if not isinstance(value, bool):
            raise ValueError(f"true or false is needed for {ftype}")
        return value
    if base in ("string", "wstring"):
        if not isinstance(value, str):
            raise ValueError(f"a string is needed for {ftype}")
        return value
    return value


def _sequence_element_class(msg: Any, name: str, ftype: str) -> type | None:
    """Class of the elements of a sequence-of-messages field, or None for other fields."""
    match = re.match(r"^(?:sequence<([^,>]+)(?:, \d+)?>|([^\[]+)\[\d*\])$", ftype)
    if not match:
        return None
    inner = match.group(1) or match.group(2)
    if "/" not in inner:
        return None
    pkg, cname = inner.split("/")[0], inner.split("/")[-1]
    return get_message_class(f"{pkg}/msg/{cname}")
