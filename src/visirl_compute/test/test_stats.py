"""Small statistics of the benchmarks: the paired test of two policies on the same scenes."""

import pytest

from visirl_compute.stats import mcnemar_exact, wilson_interval


def test_mcnemar_counts_the_discordant_scenes_and_gives_the_exact_binomial_p():
    a = [True] * 15 + [False] * 5 + [True] * 70 + [False] * 10
    b = [False] * 15 + [True] * 5 + [True] * 70 + [False] * 10
    only_a, only_b, p = mcnemar_exact(a, b)
    assert (only_a, only_b) == (15, 5)
    assert p == pytest.approx(0.0414, abs=1e-4)  # 2 * P(X <= 5), X ~ Bin(20, 1/2)
    assert mcnemar_exact(a, a) == (0, 0, 1.0)
    assert mcnemar_exact([True], [False]) == (1, 0, 1.0)
    with pytest.raises(ValueError, match="scenes"):
        mcnemar_exact([True], [True, False])


def test_wilson_interval_brackets_the_rate():
    lo, hi = wilson_interval(91, 100)
    assert lo < 0.91 < hi and (round(lo, 3), round(hi, 3)) == (0.838, 0.952)
