"""CLI flags from config dataclasses: one `--field-name` per field, its docstring as the help text."""

from __future__ import annotations

import argparse
import dataclasses

from visirl_compute.configs import field_docs, from_mapping


def add_config_flags(p: argparse.ArgumentParser, cls: type, exclude: tuple[str, ...] = ()) -> None:
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        if f.name in exclude:
            continue
        flag = "--" + f.name.replace("_", "-")
        if isinstance(f.default, bool):
            p.add_argument(flag, dest=f"{cls.__name__}.{f.name}", default=None,
                           action=argparse.BooleanOptionalAction,
                           help=f"{docs.get(f.name, '')} (default {'on' if f.default else 'off'})")
            continue
        if isinstance(f.default, tuple):
            kind = _element_type(f)
            p.add_argument(flag, dest=f"{cls.__name__}.{f.name}",
                           nargs="+" if not f.default or kind is str else len(f.default),
                           type=kind, default=None, metavar=kind.__name__.upper(),
                           help=f"{docs.get(f.name, '')} (default {' '.join(map(str, f.default)) or 'none'})")
            continue
        p.add_argument(flag, dest=f"{cls.__name__}.{f.name}", type=type(f.default), default=None,
                       metavar=type(f.default).__name__.upper(),
                       help=f"{docs.get(f.name, '')} (default {f.default})")


def _element_type(f: dataclasses.Field) -> type:
    """Element type of a tuple field: from its default, or for an empty default from its annotation."""
    if f.default:
        return type(f.default[0])
    annotation = f.type if isinstance(f.type, str) else repr(f.type)
    for name, kind in (("str", str), ("int", int)):
        if f"[{name}" in annotation:
            return kind
    return float


def config_from_args(args: argparse.Namespace, cls: type, **fixed):
    """The config of `cls` from the flags that were given (the rest default) plus `fixed` values."""
    prefix = cls.__name__ + "."
    values = {k[len(prefix):]: v for k, v in vars(args).items() if k.startswith(prefix) and v is not None}
    values.update(fixed)
    return from_mapping(cls, values)
