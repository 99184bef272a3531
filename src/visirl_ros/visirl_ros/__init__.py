"""visirl_ros: the ROS core every node and tool shares.

- ros_env:   the network rule (LOCALHOST discovery, a domain id per checkout); no rclpy
- msgtypes:  message types by name, messages <-> dicts / YAML
- convert:   Keypoints / Image / JointState <-> numpy arrays (the one converter)
- bag:       rosbag2 bags (MCAP / SQLite 3) via rosbags, schemas from the workspace's .msg files; no rclpy
- node:      the nodes' main() pattern, private nodes, QoS matched to publishers, graph waits
- params:    config dataclasses <-> declared ROS parameters
- sync:      exact-time synchronisation of several topics; no rclpy
- ros_args:  the one `--ros-args` encoder (node name, namespace, parameters, files, remaps)
- processes: workspace executables started as processes and stopped cleanly
"""
