"""visirl_ros2cli: the ros2-like verbs of `./visirl` (the ros2 CLI is not available from pip) and what they run.

- topic:           `topic list|info|echo|hz|pub`
- service:         `service list|type|call` and `param list|get|set|dump`
- bag:             `bag record|info|play|reindex`, and the `bag_record` executable for launch files
- common:          what the verbs share: a tool node, one-line errors, YAML output, signals
- launch_file:     the ROS 2 YAML launch format parsed into a launch description
- launcher:        a launch description run as `ros2 launch` does (prefixed output, respawn, clean stop)
- foxglove_bridge: the node that serves the graph to Foxglove on a local WebSocket
"""
