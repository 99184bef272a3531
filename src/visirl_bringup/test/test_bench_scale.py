"""bench scale's models: the serial fraction recovered from Amdahl speedups; the stage schedule on a toy graph."""

import pytest

from visirl_bringup.bench_scale import amdahl_fraction, amdahl_time, schedule


def test_amdahl_fraction_recovers_f():
    f = 0.12
    speed = {n: 1 / (f + (1 - f) / n) for n in (1, 2, 4, 8)}
    assert amdahl_fraction(speed) == pytest.approx(f, abs=1e-9)
    assert amdahl_fraction({1: 1.0}) != amdahl_fraction({1: 1.0})  # NaN without a second point
    assert amdahl_time(100.0, 0.1, 10) == pytest.approx(19.0)


def test_schedule_waits_for_deps_and_budgets_and_splits_evaluations():
    stages = {"a": {"seconds": 10, "deps": [], "cpus": 2, "kind": "train"},
              "b": {"seconds": 4, "deps": ["a"], "cpus": 1, "kind": "train"},
              "c": {"seconds": 4, "deps": ["a"], "cpus": 1, "kind": "train"},
              "e": {"seconds": 8, "deps": ["b"], "cpus": 1, "kind": "eval", "episodes": 30}}
    assert schedule(stages, 2, {}) == 10 + 4 + 8  # b and c side by side, then e on one core
    assert schedule(stages, 1, {}) == 10 + 4 + 4 + 8
    # With 4 cores the evaluation takes the 3 free ones: 8 s at f = 0 -> 8/3 s.
    assert schedule(stages, 4, {"eval": 0.0}) == pytest.approx(10 + 4 + 8 / 3)
