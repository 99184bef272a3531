"""Memory of a running process, read from /proc (Linux; no rclpy)."""

from __future__ import annotations


def current_rss_mb(pid: int | None = None) -> float:
    """Current resident set size (MiB) of this process, or of process `pid`, from /proc; NaN if unreadable."""
    try:
        with open(f"/proc/{'self' if pid is None else int(pid)}/statm") as f:
            pages = int(f.read().split()[1])
        return pages * (4096 / 2**20)
    except OSError:
        return float("nan")
