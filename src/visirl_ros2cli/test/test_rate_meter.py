"""The statistics `topic hz` prints."""

import pytest

from visirl_ros2cli.topic import RateMeter


def test_rate_meter_statistics():
    meter = RateMeter(window=100)
    t = 0.0
    for k in range(61):
        meter.tick(t)
        t += 1 / 30 if k % 2 else 1 / 30 + 0.002
    s = meter.stats()
    assert s["window"] == 61
    assert s["rate"] == pytest.approx(29.0, rel=0.02)
    assert s["min"] == pytest.approx(1 / 30) and s["max"] == pytest.approx(1 / 30 + 0.002)
    assert "average rate" in RateMeter.format(s)


def test_rate_meter_window_slides():
    meter = RateMeter(window=5)
    for k in range(100):
        meter.tick(k * 0.1)
    assert meter.stats()["window"] == 6
    assert RateMeter(3).stats() is None
