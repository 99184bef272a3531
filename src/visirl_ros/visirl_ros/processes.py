"""Start workspace nodes as their own processes and stop them cleanly (what `ros2 launch` would do); their
`--ros-args` come from visirl_ros.ros_args."""

from __future__ import annotations

import contextlib
import signal
import subprocess
from pathlib import Path
from typing import Iterator, Mapping


def executable(pkg: str, exe: str) -> str:
    """Path of an installed executable, found through the ament index (<prefix>/lib/<pkg>/<exe>)."""
    from ament_index_python.packages import get_package_prefix

    return str(Path(get_package_prefix(pkg)) / "lib" / pkg / exe)


@contextlib.contextmanager
def launched(commands: list[list[str]], env: Mapping[str, str]) -> Iterator[list[subprocess.Popen]]:
    """Run each command as a process (stderr kept for error messages); on exit SIGINT them, wait up to
    10 s, then kill what is left."""
    procs = [subprocess.Popen(cmd, env=dict(env), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for cmd in commands]
    try:
        yield procs
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def check_alive(procs: list[subprocess.Popen]) -> bool:
    """True while every process runs; RuntimeError with the last line of its stderr when one has exited."""
    for p in procs:
        if p.poll() is not None:
            tail = (p.stderr.read() if p.stderr else "").strip().splitlines()[-1:]
            raise RuntimeError(f"{Path(p.args[0]).name} exited early: {' '.join(tail) or p.returncode}")
    return True
