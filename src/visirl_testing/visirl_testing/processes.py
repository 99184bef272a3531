"""Process helpers for tests: the `./visirl` command line in this interpreter, a command's main() run in process
with its output captured, SIGKILL in the middle of a training, and polling waits for what another thread or
process fills."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable


def cli_command(*args: str) -> list[str]:
    """argv that runs `./visirl <args>`'s Python side in this interpreter (no bootstrap round trip)."""
    return [sys.executable, "-m", "visirl_bringup.cli", *args]


def run_captured(main: Callable[[list[str]], int], *argv) -> tuple[int, str]:
    """(status, stdout + stderr) of a command-line `main(argv)` run in this process (e.g. visirl_bringup.cli.main
    for `./visirl ARGV`); SystemExit gives the status, and the signal handlers a verb installs are restored."""
    import contextlib
    import io

    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    text = io.StringIO()
    try:
        with contextlib.redirect_stdout(text), contextlib.redirect_stderr(text):
            code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    finally:
        for s, h in saved.items():
            signal.signal(s, h)
    return int(code or 0), text.getvalue()


def sigkill_during(test_file: str, function: str, checkpoint, settle: float = 0.3, timeout: float = 120.0) -> int:
    """Run `function(checkpoint)` of the test module `test_file` in a child process and SIGKILL it once it has
    written `checkpoint` (and `settle` s more, so that the kill lands between or during later checkpoint writes).
    AssertionError if the child finished or failed before it could be killed (the test would prove nothing).
    Returns the step of the checkpoint the kill left (it is whole: checkpoints are written atomically), so the
    test can resume to a step a little past it and compare with an uninterrupted run to that step."""
    checkpoint = Path(checkpoint)
    code = (f"import importlib.util, sys\n"
            f"spec = importlib.util.spec_from_file_location('_killed', {str(test_file)!r})\n"
            f"mod = importlib.util.module_from_spec(spec); spec.loader.exec_module(mod)\n"
            f"mod.{function}({str(checkpoint)!r})\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + timeout
        while not checkpoint.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(settle)
        assert proc.poll() is None, f"the training ended before it was killed: {proc.stderr.read()[-2000:]}"
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    from visirl_compute.checkpoint import load_checkpoint

    return int(load_checkpoint(checkpoint)[1]["step"])


def wait_for(predicate: Callable[[], bool], timeout: float = 10.0, step: float = 0.02) -> bool:
    """Poll `predicate` (no spinning: for what another thread fills, e.g. a WebSocket client) until it holds or
    `timeout` s pass; returns whether it held."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step)
    return False
