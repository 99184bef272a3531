"""The thread policy: every visirl process that runs torch work takes its share of the machine's cores.

Each such process writes the threads it wants into a ledger (one small file per process in
/tmp/visirl-threads-<uid>/, or $VISIRL_THREAD_LEDGER). Its share is what it wants while the wants of all the
live processes fit the cores, else its want scaled down to fit (at least 1). Training loops re-read the share
every few seconds (`ThreadBudget.refresh`) and change torch's threads when it changed. So a second job
started beside a 2-thread training moves both to one thread each, and each runs ~1.7x slower than alone
instead of ~6x: two 2-thread jobs on 2 cores make their OpenMP threads spin-wait for each other
(`./visirl bench threads`). A process alone keeps what it asked for, so its results (which depend on the
thread count) are those of the same run on an idle machine; a run whose threads changed records when.
"""

from __future__ import annotations

import atexit
import os
import sys
import time
from pathlib import Path


def ledger_dir() -> Path:
    return Path(os.environ.get("VISIRL_THREAD_LEDGER") or f"/tmp/visirl-threads-{os.getuid()}")


def _start_time(pid: int) -> str | None:
    """The kernel's start time of `pid` (tells a live process from a reused pid), None if it is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


class ThreadBudget:
    """This process's entry in the ledger: `wanted` threads; `share()` what it may use now."""

    def __init__(self, wanted: int, interval: float = 2.0, machine_cores: int | None = None):
        if wanted < 1:
            raise ValueError(f"threads must be >= 1, got {wanted}")
        self.wanted, self.interval = int(wanted), float(interval)
        self.cores = machine_cores or cores()
        self.dir = ledger_dir()
        self.dir.mkdir(parents=True, exist_ok=True)
        self.path = self.dir / f"{os.getpid()}-{_start_time(os.getpid())}"
        self.path.write_text(str(self.wanted))
        self.current = 0
        self.changes: list[list] = []  # [seconds since the budget was made, threads] at every change
        self._t0 = self._last = time.monotonic()
        atexit.register(self.close)

    def others(self) -> int:
        """Threads the other live processes of the ledger want (stale entries are removed)."""
        total = 0
        for f in self.dir.iterdir():
            if f == self.path:
                continue
            pid, _, start = f.name.partition("-")
            if not pid.isdigit() or _start_time(int(pid)) != start:
                f.unlink(missing_ok=True)
                continue
            try:
                total += max(1, int(f.read_text() or 1))
            except (OSError, ValueError):
                continue
        return total

    def share(self) -> int:
        total = self.wanted + self.others()
        if total <= self.cores:
            return self.wanted
        return max(1, (self.wanted * self.cores) // total)

    def refresh(self, force: bool = False) -> int:
        """The threads to use now, applied to torch when they changed (at most every `interval` s)."""
        now = time.monotonic()
        if not force and self.current and now - self._last < self.interval:
            return self.current
        self._last = now
        n = self.share()
        if n != self.current:
            import torch

            torch.set_num_threads(n)
            if self.current:
                self.changes.append([round(now - self._t0, 1), n])
                print(f"threads: {self.current} -> {n} ({self.wanted} wanted; other visirl jobs want "
                      f"{self.others()} of {self.cores} cores)", file=sys.stderr)
            self.current = n
        return n

    def close(self) -> None:
        self.path.unlink(missing_ok=True)


_PROCESS: ThreadBudget | None = None


def process_budget(wanted: int) -> ThreadBudget:
    """This process's ThreadBudget (one per process, re-registered when `wanted` changes), applied."""
    global _PROCESS
    if _PROCESS is None or _PROCESS.wanted != wanted:
        if _PROCESS is not None:
            _PROCESS.close()
        _PROCESS = ThreadBudget(wanted)
    _PROCESS.refresh(force=True)
    return _PROCESS


def release() -> None:
    """Leave the ledger (a worker process between tasks)."""
    global _PROCESS
    if _PROCESS is not None:
        _PROCESS.close()
        _PROCESS = None
