"""Fixtures for this package's tests: the shared ones from visirl_tools.testing (see tests/conftest.py)."""

from visirl_tools.testing import (  # noqa: F401  (fixtures and hooks are found by name)
    executor,
    make_node,
    pytest_configure,
    ros_context,
    ros_subprocess_env,
    spin_until_fixture,
)
