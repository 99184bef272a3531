# The trained system live: `./visirl launch` (after `./visirl pipeline`). ROS 2 YAML launch format.
#   ./visirl launch                          the pipeline's best policy, scene after scene, in real time
#   ./visirl launch --record runs/live_bag   ... and record every topic (but the overlay) to a bag
#   ./visirl launch run:=runs/other seed:=500 target_jitter:=0.08
#   ./visirl launch depth:=true              an RGB-D camera: /keypoints carry 3D points in panda_link0
#   ./visirl launch policy:=irl:points_frame_weighted   the paper's chain on 3D keypoints (RUN/points; depth:=true by itself)
# Watch it: Foxglove app > Open connection > Foxglove WebSocket > ws://localhost:8765 (foxglove:=false: no bridge).
# In a second shell: ./visirl topic list | hz /camera/image_raw | echo /visirl/episode,
# ./visirl service call /sim/reset "{seed: 7}", ./visirl param set /mpc_node iterations 20.
# RUN/live/params.yaml (the goal file, the policy's MPC settings, the detector the camera follows) is written by
# the pipeline, or by `./visirl launch` when it is missing (--prepare rewrites it).
launch:
- arg: {name: run, default: runs/pipeline, description: "a ./visirl pipeline output folder (models, data, live)"}
- arg: {name: policy, default: "", description: "the policy that acts (./visirl launch writes RUN/live/ for it): irl:task_frame when none is given; irl:points_frame_weighted, ..."}
- arg: {name: seed, default: "20000", description: "seed of the first scene (then +1 per episode)"}
- arg: {name: recording, default: "false", description: "true: record every topic but the overlay (--record DIR sets it)"}
- arg: {name: record, default: runs/live_bag, description: "bag folder the recorder writes (--record DIR)"}
- arg: {name: target_jitter, default: "0.0", description: "m: > 0 moves the target cube per scene (0.08: moved-target scenes)"}
- arg: {name: respawn, default: "true", description: "restart keypoint_node and mpc_node when they exit"}
- arg: {name: depth, default: "false", description: "true: an RGB-D camera (depth, CameraInfo, /tf_static) and 3D keypoints (Keypoints.points)"}
- arg: {name: mode, default: realtime, description: "sim_node mode: realtime (30 Hz wall clock) or fast"}
- arg: {name: foxglove, default: "true", description: "serve the graph to the Foxglove app on ws://127.0.0.1:PORT"}
- arg: {name: foxglove_port, default: "8765", description: "foxglove_bridge's WebSocket port"}

- node:
    pkg: visirl_sim
    exec: sim_node
    name: sim_node
    param:
    - {from: $(var run)/live/params.yaml}
    - {name: mode, value: $(var mode)}
    - {name: seed, value: $(var seed)}
    - {name: auto_reset, value: true}
    - {name: auto_reset_delay, value: 1.5}
    - {name: command_timeout, value: 0.25}
    - {name: publish_clock, value: true}
    - {name: big_cube_jitter, value: $(var target_jitter)}
    - {name: render_depth, value: $(var depth)}

- node:
    pkg: visirl_perception
    exec: keypoint_node
    name: keypoint_node
    respawn: $(var respawn)
    param:
    - {from: $(var run)/live/params.yaml}
    - {name: use_sim_time, value: true}
    - {name: use_depth, value: $(var depth)}

- node:
    pkg: visirl_planner
    exec: mpc_node
    name: mpc_node
    respawn: $(var respawn)
    param:
    - {from: $(var run)/live/params.yaml}
    - {name: use_sim_time, value: true}
    - {name: stale_after, value: 0.3}

- node:
    pkg: visirl_ros2cli
    exec: bag_record
    name: recorder
    if: $(var recording)
    args: "-a -x ^/keypoints/image$ -o $(var record)"

- node:
    pkg: visirl_ros2cli
    exec: foxglove_bridge
    name: foxglove_bridge
    if: $(var foxglove)
    param:
    - {name: port, value: $(var foxglove_port)}
