"""visirl_testing: test support for every package's tests (registered by the root conftest.py).

- fixtures:        the pytest plugin: a claimed ROS_DOMAIN_ID per test process, an rclpy.Context per test, executors,
                   `make_node`, `spin_until`, the child processes' environment
- foxglove_client: a minimal Foxglove WebSocket client (and protobuf reader) for the bridge's tests
- processes:       process helpers: the `./visirl` command line, SIGKILL in the middle of a run, waits
- linear_dynamics: a known, linear stand-in for the learned dynamics (the planner's and IRL's tests)
- points_world:    a toy world of 3D keypoints with demonstrations and a known model under end-effector actions
                   (the points_frame costs' tests)
- gradients:       central finite differences against autograd (IRL's outer gradients)
- ray_cluster:     a `ray start --head` on the machine beside a test (the local-Ray tests)
"""
