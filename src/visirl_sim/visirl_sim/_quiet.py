"""Silence what PyBullet's C code prints on import and on connect ("pybullet build time", "argv[0]=")."""

from __future__ import annotations

import contextlib
import os
import sys


@contextlib.contextmanager
def quiet_c_output():
    """Redirect the process's stdout/stderr file descriptors to /dev/null for the duration."""
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        saved = [os.dup(1), os.dup(2)]
    except (OSError, ValueError):  # no real file descriptors (e.g. captured by a test runner)
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)
