"""Shared pieces of the CLI verbs: errors, a short-lived tool node, YAML output."""

from __future__ import annotations

import contextlib
import os
import sys
from typing import Any, Iterator

import yaml


class CliError(RuntimeError):
    """A user-facing failure: printed as one line `error: ...`, exit status 1, no traceback."""


def run_guarded(func, args) -> int:
    """Run a verb; CliError and our library errors become one line on stderr and exit status 1."""
    from visirl_tools.bag import BagError
    from visirl_tools.msgtypes import MessageTypeError

    try:
        return int(func(args) or 0)
    except (CliError, BagError, MessageTypeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 0


@contextlib.contextmanager
def tool_node(name: str, signal_handlers: bool = True) -> Iterator[Any]:
    """A hidden, short-lived node for a CLI tool, in a context of its own under the network rule."""
    from visirl_tools.rosnode import private_node

    with private_node(f"_visirl_{name}_{os.getpid()}", signal_handlers=signal_handlers, enable_rosout=False,
                      start_parameter_services=False) as (node, _executor):
        yield node


def absolute_topic(name: str) -> str:
    return name if name.startswith("/") else "/" + name


def to_yaml(data: Any) -> str:
    """Block-style YAML as ros2 topic echo prints it (keys in field order)."""
    if not isinstance(data, (dict, list)):
        return yaml.safe_dump(data, default_flow_style=False, sort_keys=False, width=1 << 16).removesuffix("...\n")
    return yaml.safe_dump(data, default_flow_style=False, sort_keys=False, width=1 << 16, allow_unicode=True)
