"""Helpers for the per-component config dataclasses (no rclpy).

Every component has one frozen dataclass with a docstring (a string literal) under each field and
validation in `__post_init__`. These helpers map YAML files, ROS parameters and CLI flags onto them.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import textwrap
from typing import Any, Mapping, TypeVar


T = TypeVar("T")


def from_mapping(cls: type[T], values: Mapping[str, Any]) -> T:
    """Build `cls` from a dict (YAML, ROS parameters); unknown keys are an error naming them.

    Values are converted to the type of the field's default (tuples from lists, float from int).
    """
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown field(s) {', '.join(unknown)} (known: {', '.join(fields)})")
    kwargs = {}
    for key, value in values.items():
        default = fields[key].default
        if isinstance(default, tuple):
            kwargs[key] = tuple(value)
        elif isinstance(default, bool):
            if not isinstance(value, bool):
                raise ValueError(f"{cls.__name__}.{key}: expected true or false, got {value!r}")
            kwargs[key] = value
        elif default is None or default is dataclasses.MISSING:
            kwargs[key] = value
        else:
            try:
                kwargs[key] = type(default)(value)
            except (TypeError, ValueError):
                raise ValueError(f"{cls.__name__}.{key}: expected {type(default).__name__}, got {value!r}") from None
    return cls(**kwargs)


def parse_assignments(items, what: str) -> dict[str, Any]:
    """FIELD=VALUE strings (command-line flags, YAML lists) as a dict, each value read as a YAML scalar
    (30 -> 30, 0.02 -> 0.02, true -> True); ValueError naming `what` and the item without '='."""
    import yaml

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"{what} {item!r}: expected FIELD=VALUE")
        out[key.strip()] = yaml.safe_load(value)
    return out


def to_dict(config: Any) -> dict[str, Any]:
    """Plain dict of a config (tuples as lists), e.g. to store in a checkpoint or a YAML file."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()}


def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of a dataclass, for --help texts and ROS parameter descriptors."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass) or klass is object:
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):
            continue
        body = tree.body[0].body
        for node, nxt in zip(body, body[1:]):
            if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                    and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)):
                docs[node.target.id] = " ".join(str(nxt.value.value).split())
    return docs
