"""visirl_tools: the helpers every visirl package shares and the `./visirl` command-line tools.

- ros_env:   the network rule (LOCALHOST discovery, domain ids); no rclpy
- msgtypes:  message types by name, messages <-> dicts/YAML; no rclpy node
- convert:   Keypoints/Image/JointState <-> numpy arrays (the one converter)
- bag:       rosbag2 bags (MCAP/SQLite 3) via rosbags, schemas from the workspace's .msg files; no rclpy
- rosnode:   node main() pattern, QoS matched to publishers, graph waits, log-once
- testing:   pytest fixtures (own rclpy.Context per test, executors, spin_until)
- cli:       `./visirl topic ...`, `./visirl bag ...` and the job verbs
"""
