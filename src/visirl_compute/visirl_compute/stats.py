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


def mcnemar_exact(a: list[bool], b: list[bool]) -> tuple[int, int, float]:
    """Paired successes of two policies on the same scenes: (scenes only a placed, scenes only b placed, the
    exact two-sided McNemar p-value, a binomial test of the discordant pairs)."""
    if len(a) != len(b):
        raise ValueError(f"mcnemar_exact: {len(a)} against {len(b)} scenes")
    only_a = sum(bool(x) and not bool(y) for x, y in zip(a, b))
    only_b = sum(bool(y) and not bool(x) for x, y in zip(a, b))
    n, k = only_a + only_b, min(only_a, only_b)
    p = 1.0 if n == 0 else min(1.0, 2 * sum(math.comb(n, i) for i in range(k + 1)) / 2 ** n)
    return only_a, only_b, p


def spearman(a, b) -> float:
    """Spearman's rank correlation of two equal-length sequences (average ranks for ties); NaN if either is
    constant."""
    import numpy as np
    from scipy.stats import rankdata

    ra, rb = rankdata(a), rankdata(b)
    ra, rb = ra - ra.mean(), rb - rb.mean()
    den = np.sqrt((ra ** 2).sum() * (rb ** 2).sum())
    return float((ra * rb).sum() / den) if den > 0 else float("nan")


def auc(score, label) -> float | None:
    """ROC AUC of `score` for the boolean `label` (Mann-Whitney U over average ranks); None without both classes."""
    import numpy as np
    from scipy.stats import rankdata

    label = np.asarray(label, bool)
    if label.all() or not label.any():
        return None
    r = rankdata(score)
    n1, n0 = int(label.sum()), int((~label).sum())
    return float((r[label].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))
