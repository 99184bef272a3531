"""Fixtures for the cross-package and whole-graph tests (and, via the root conftest.py, every package's).

They live in visirl_testing.fixtures, registered as a pytest plugin by the root conftest.py, so that each
package's test/ folder uses the same ones:

- a ROS_DOMAIN_ID per test session, with LOCALHOST discovery, set before any context exists;
- `ros_context`: a fresh rclpy.Context per test, shut down after it;
- `executor`: a SingleThreadedExecutor bound to that context; `make_node(name)` builds nodes in it;
- `spin_until(predicate, timeout=10)`: spin until the predicate holds or the deadline passes (never a
  fixed sleep); returns whether it held;
- `spin_for(seconds)`: spin for a fixed time (pacing a publisher, a window in which nothing may arrive);
- `ros_subprocess_env`: the environment for child processes (same domain, so they see the test's nodes);
- `recorded_demos` (root conftest.py): two demonstrations recorded once per session through the graph.
"""
