"""Small statistics used by benchmarks and evaluation (no rclpy)."""

from __future__ import annotations

import math



def wilson_interval(successes: int, trials: int, z: float = 1.96) -> tuple[float, float]:
    """95 % (z = 1.96) Wilson score interval of a success rate; (0, 1) for no trials."""
    if trials <= 0:
        return 0.0, 1.0
    p = successes / trials
    denom = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def current_rss_mb(pid: int | None = None) -> float:
    """Current resident set size (MiB) of this process, or of process `pid`, from /proc; NaN if unreadable."""
    try:
        with open(f"/proc/{'self' if pid is None else int(pid)}/statm") as f:
            pages = int(f.read().split()[1])
        return pages * (4096 / 2**20)
    except OSError:
        return float("nan")
