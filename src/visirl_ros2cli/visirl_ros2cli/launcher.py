"""Run a launch description (visirl_ros2cli.launch_file) as `ros2 launch` does: one process per entry, output
prefixed with its name, exits reported, `respawn` honoured, and a clean stop on Ctrl-C / SIGTERM.

Every process runs in a session of its own (so a terminal's Ctrl-C reaches only the launcher, which then stops
each child in order) and gets SIGTERM from the kernel if the launcher itself dies (PR_SET_PDEATHSIG): no
process outlives a launch, however it ends. Stop: SIGINT to every child, up to `stop_timeout` s for them to
finish (a recorder completes its bag), then SIGTERM, then SIGKILL.
"""

from __future__ import annotations

import ctypes
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from typing import Callable, Mapping, TextIO

from visirl_ros2cli.launch_file import LaunchDescription, Process

PR_SET_PDEATHSIG = 1


def _child_setup() -> None:  # runs in the child between fork and exec
    signal.signal(signal.SIGINT, signal.SIG_DFL)  # even if the launcher was started with SIGINT ignored
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


class Running:
    """One launched process and its bookkeeping."""

    def __init__(self, spec: Process, index: int):
        self.spec, self.index = spec, index
        self.proc: subprocess.Popen | None = None
        self.tail: deque[str] = deque(maxlen=20)
        self.starts = 0
        self.restart_at: float | None = None
        self.reader: threading.Thread | None = None

    @property
    def label(self) -> str:
        return f"{self.spec.name}-{self.index}"


class Launcher:
    """Start, watch and stop the processes of a launch description.

    on_tick(launcher) is called about every `tick` s from the run loop (the live graph's monitor lives there).
    """

    def __init__(self, desc: LaunchDescription, env: Mapping[str, str], out: TextIO = sys.stdout,
                 stop_timeout: float = 10.0, tick: float = 0.05, on_tick: Callable[["Launcher"], None] | None = None):
        self.desc, self.env, self.out = desc, dict(env), out
        self.stop_timeout, self.tick, self.on_tick = stop_timeout, tick, on_tick
        self.running = [Running(p, i + 1) for i, p in enumerate(desc.processes)]
        self.stop_signal: int | None = None
        self.failed: list[str] = []  # processes that exited with an error (not on our stop)
        self._lock = threading.Lock()

    # --- output ----------------------------------------------------------------------------------

    def say(self, text: str, label: str = "launch") -> None:
        with self._lock:
            print(f"[{label}] {text}", file=self.out, flush=True)

    def _pump(self, r: Running, proc: subprocess.Popen) -> None:
        for line in proc.stdout:  # type: ignore[union-attr]
            line = line.rstrip("\n")
            r.tail.append(line)
            self.say(line, r.label)

    # --- processes -------------------------------------------------------------------------------

    def start(self, r: Running) -> None:
        r.proc = subprocess.Popen(r.spec.cmd, env=self.env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  stdin=subprocess.DEVNULL, text=True, bufsize=1, start_new_session=True,
                                  preexec_fn=_child_setup)
        r.starts += 1
        r.restart_at = None
        r.tail.clear()
        r.reader = threading.Thread(target=self._pump, args=(r, r.proc), daemon=True)
        r.reader.start()
        again = f" (start {r.starts})" if r.starts > 1 else ""
        self.say(f"process started with pid [{r.proc.pid}]{again}", r.label)

    def alive(self) -> list[Running]:
        return [r for r in self.running if r.proc is not None and r.proc.poll() is None]

    def _reap(self) -> None:
        now = time.monotonic()
        for r in self.running:
            if r.proc is None:
                if r.restart_at is not None and now >= r.restart_at and self.stop_signal is None:
                    self.start(r)
                continue
            code = r.proc.poll()
            if code is None:
                continue
            if r.reader is not None:
                r.reader.join(timeout=1.0)
            last = next((t for t in reversed(r.tail) if t.strip()), "")
            how = f"signal {-code} ({signal.Signals(-code).name})" if code < 0 else f"exit code {code}"
            level = "process has finished cleanly" if code == 0 else f"process has died [{how}]"
            self.say(f"{level}{': ' + last if code and last else ''}", r.label)
            if code != 0:
                self.failed.append(r.label)
            r.proc = None
            if r.spec.respawn and self.stop_signal is None:
                r.restart_at = now + r.spec.respawn_delay
                self.say(f"respawning in {r.spec.respawn_delay:g} s", r.label)

    def kill(self, name: str, sig: int = signal.SIGKILL) -> int:
        """Send `sig` to the process named `name` (tests, fault scripts); returns its pid."""
        r = next(r for r in self.running if r.spec.name == name)
        if r.proc is None:
            raise RuntimeError(f"{name} is not running")
        r.proc.send_signal(sig)
        return r.proc.pid

    def pid(self, name: str) -> int | None:
        r = next(r for r in self.running if r.spec.name == name)
        return None if r.proc is None or r.proc.poll() is not None else r.proc.pid

    # --- the run loop ----------------------------------------------------------------------------

    def request_stop(self, signum: int = signal.SIGINT) -> None:
        if self.stop_signal is None:
            self.stop_signal = signum

    def run(self, duration: float | None = None, install_signals: bool = True) -> int:
        """Start everything, watch until a stop is requested (signal, `duration` s, or every process gone
        without respawn), stop everything. Exit status: 0 after `duration` or when all ended by themselves (1 if
        one of them failed); 130 / 143 when stopped by SIGINT / SIGTERM (as a shell reports it)."""
        old = {}
        if install_signals:
            for s in (signal.SIGINT, signal.SIGTERM):
                old[s] = signal.signal(s, lambda signum, _f: self.request_stop(signum))
        t0 = time.monotonic()
        all_exited = False
        try:
            for r in self.running:
                self.start(r)
            while self.stop_signal is None:
                self._reap()
                if not self.alive() and not any(r.restart_at for r in self.running):
                    self.say("all processes have exited")
                    all_exited = True
                    break
                if duration is not None and time.monotonic() - t0 >= duration:
                    break
                if self.on_tick is not None:
                    self.on_tick(self)
                else:
                    time.sleep(self.tick)
        finally:
            self.stop()
            for s, h in old.items():
                signal.signal(s, h)
        if self.stop_signal is None:
            return 1 if self.failed and all_exited else 0
        return {signal.SIGINT: 130, signal.SIGTERM: 143}.get(self.stop_signal, 1)

    def stop(self) -> None:
        """SIGINT every child (in reverse start order), then SIGTERM / SIGKILL whoever does not exit in time."""
        todo = [r for r in reversed(self.running) if r.proc is not None and r.proc.poll() is None]
        for r in self.running:
            r.restart_at = None
        if todo:
            self.say(f"stopping {len(todo)} process(es)")
        for r in todo:
            r.proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + self.stop_timeout  # then 5 s more after SIGTERM before SIGKILL
        for sig in (signal.SIGTERM, signal.SIGKILL):
            for r in todo:
                try:
                    r.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    self.say(f"still running: sending {signal.Signals(sig).name}", r.label)
                    r.proc.send_signal(sig)
            deadline = time.monotonic() + 5.0
        for r in todo:
            r.proc.wait()
            if r.reader is not None:
                r.reader.join(timeout=1.0)
            code = r.proc.returncode
            self.say("stopped" if code in (0, -2, -15, 130, 143) else f"stopped with exit code {code}", r.label)
            r.proc = None
