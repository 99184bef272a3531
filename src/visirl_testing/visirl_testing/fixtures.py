"""pytest fixtures for visirl's ROS tests (used by tests/conftest.py and each package's test/conftest.py).

- Each test session gets its own ROS_DOMAIN_ID (and LOCALHOST discovery), set before any rclpy
  context exists, so a test run never sees a live graph or another test run.
- `ros_context`: a fresh `rclpy.Context` per test, shut down afterwards.
- `executor`: a SingleThreadedExecutor bound to that context; `make_node` builds nodes in it.
- `spin_until(predicate, timeout)`: spins that executor until the predicate holds or the deadline
  passes; never a fixed sleep.
- `spin_for(seconds)`: spins it for a fixed time: pacing a publisher, or a window in which nothing may
  arrive; not a wait for something to be ready (that is `spin_until`).
- `ros_subprocess_env`: the environment for child processes (same domain, so they see the test's nodes).
"""

from __future__ import annotations

import os
from typing import Callable

import pytest

from visirl_ros.node import DEFAULT_TIMEOUT_S, spin_until  # noqa: F401  (re-exported)
from visirl_ros.ros_env import DISCOVERY_RANGE_VAR, DOMAIN_ID_VAR, apply_network_defaults, claim_domain_id


def pytest_configure(config) -> None:
    # Each pytest process (the run, and each pytest-xdist worker gw0, gw1, ...) claims a domain no other
    # visirl process on the machine holds: parallel tests, recording sessions and evaluations never meet.
    domain = os.environ.get("VISIRL_TEST_DOMAIN_ID") or str(claim_domain_id())
    os.environ[DOMAIN_ID_VAR] = domain
    os.environ[DISCOVERY_RANGE_VAR] = "LOCALHOST"
    apply_network_defaults()


@pytest.fixture
def ros_context():
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(os.environ[DOMAIN_ID_VAR]))
    try:
        yield ctx
    finally:
        ctx.try_shutdown()


@pytest.fixture
def executor(ros_context):
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor(context=ros_context)
    try:
        yield ex
    finally:
        ex.shutdown()


@pytest.fixture
def make_node(ros_context, executor):
    """make_node(name, cls=None, **kwargs): a node in the test's context, added to its executor."""
    import rclpy
    from rclpy.node import Node

    nodes: list[Node] = []

    def factory(name: str = "test_node", cls: type | None = None, **kwargs) -> Node:
        if cls is None:
            node = rclpy.create_node(name, context=ros_context, **kwargs)
        else:
            node = cls(context=ros_context, **kwargs)
        executor.add_node(node)
        nodes.append(node)
        return node

    try:
        yield factory
    finally:
        for node in nodes:
            executor.remove_node(node)
            node.destroy_node()


@pytest.fixture(name="spin_until")
def spin_until_fixture(executor):
    """spin_until(predicate, timeout=10.0) on the test's executor."""

    def spin(predicate: Callable[[], bool], timeout: float = DEFAULT_TIMEOUT_S) -> bool:
        return spin_until(executor, predicate, timeout)

    return spin


@pytest.fixture(name="spin_for")
def spin_for_fixture(executor):
    """spin_for(seconds) on the test's executor: callbacks run, nothing is awaited."""

    def spin(seconds: float) -> None:
        spin_until(executor, lambda: False, seconds)

    return spin


@pytest.fixture
def ros_subprocess_env() -> dict[str, str]:
    """Environment for child processes: this session's domain, LOCALHOST discovery, unbuffered output."""
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    return env
