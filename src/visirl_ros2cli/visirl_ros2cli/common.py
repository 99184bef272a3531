"""Shared pieces of the CLI verbs: errors, a short-lived tool node, YAML output."""

from __future__ import annotations

import contextlib
import os
import sys
from typing import Any, Iterator

import yaml


class CliError(RuntimeError):
    """A user-facing failure: printed as one line `error: ...`, exit status 1, no traceback."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C's KeyboardInterrupt, so that every `finally` runs."""


def _on_sigterm(_signum, _frame) -> None:
    raise Terminated()


def install_sigterm() -> None:
    """SIGTERM unwinds like Ctrl-C (Terminated) instead of killing the process mid-write; SIGINT is Ctrl-C."""
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _on_sigterm)
        # Ctrl-C raises KeyboardInterrupt even where the shell started us with SIGINT ignored (a background job
        # of a script), so `kill -INT` stops a tool as Ctrl-C does.
        signal.signal(signal.SIGINT, signal.default_int_handler)


def interrupted_status(exc: BaseException) -> int:
    """The exit status of a verb stopped by a signal, as a shell reports it: 130 (SIGINT), 143 (SIGTERM)."""
    return 143 if isinstance(exc, Terminated) else 130


def run_guarded(func, args) -> int:
    """Run a verb; CliError and our library errors become one line on stderr and exit status 1; Ctrl-C and
    SIGTERM stop it quietly (no traceback) with status 130 / 143."""
    from rclpy.executors import ExternalShutdownException

    from visirl_ros.bag import BagError
    from visirl_ros.msgtypes import MessageTypeError

    install_sigterm()
    try:
        return int(func(args) or 0)
    except (CliError, BagError, MessageTypeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        return interrupted_status(exc)
    except ExternalShutdownException:
        return 130


@contextlib.contextmanager
def tool_node(name: str, signal_handlers: bool = False) -> Iterator[Any]:
    """A hidden, short-lived node for a CLI tool, in a context of its own under the network rule. No rclpy
    signal handlers: Ctrl-C / SIGTERM raise in the tool's loop (run_guarded), so the context stays valid until
    the `with` block has cleaned up (rclpy's handlers would shut it down under a publishing loop)."""
    from visirl_ros.node import private_node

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
