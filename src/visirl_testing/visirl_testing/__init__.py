"""visirl_testing: test support for every package's tests (registered by the root conftest.py).

- fixtures:        the pytest plugin: a ROS_DOMAIN_ID per session, an rclpy.Context per test, executors,
                   `make_node`, `spin_until`, the child processes' environment
- foxglove_client: a minimal Foxglove WebSocket client (and protobuf reader) for the bridge's tests
- processes:       process helpers: the `./visirl` command line, SIGKILL in the middle of a run, waits
- linear_dynamics: a known, linear stand-in for the learned dynamics (the planner's and IRL's tests)
- ray_cluster:     a `ray start --head` on the machine beside a test (the local-Ray tests)
"""
