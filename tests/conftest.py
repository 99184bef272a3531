"""Fixtures for the cross-package and whole-graph tests.

They live in visirl_tools.testing so that every package's own test/ folder can use the same ones:
a ROS_DOMAIN_ID per test session (with LOCALHOST discovery), a fresh rclpy.Context per test
(`ros_context`), an executor bound to it (`executor`), nodes in it (`make_node`), `spin_until`
(spin until a predicate holds or a deadline passes, never a fixed sleep) and `ros_subprocess_env`.
"""

from visirl_tools.testing import (  # noqa: F401  (fixtures and hooks are found by name)
    executor,
    make_node,
    pytest_configure,
    ros_context,
    ros_subprocess_env,
    spin_until_fixture,
)
