"""Fixtures of the planner's tests."""

import pytest


@pytest.fixture
def no_kinematics(monkeypatch):
    """The robot's kinematic model disabled: any use raises."""
    from visirl_description import kinematics

    def refuse(*_a, **_k):
        raise AssertionError("forward kinematics used")

    for name in ("forward", "frame", "yaw"):
        monkeypatch.setattr(kinematics.PandaFK, name, refuse)
