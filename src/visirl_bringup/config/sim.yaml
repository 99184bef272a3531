# Parameters of sim_node and expert_node (ROS 2 params file):
#   ./visirl run visirl_sim sim_node --ros-args --params-file src/visirl_bringup/config/sim.yaml
# Every SimConfig / ExpertConfig field is a parameter; `./visirl run visirl_sim sim_node --ros-args
# --help` is not available without ros2cli, so the fields are documented in visirl_sim/config.py and expert.py.
sim_node:
  ros__parameters:
    mode: realtime          # realtime | fast | lockstep
    seed: 0
    publish_clock: true
    lockstep_timeout: 1.0
    auto_reset: false
    camera_frame_id: camera
    image_size: 64
    camera_views: 1         # 2: a second camera (camera2_eye -> camera2_target) beside the first, one side-by-side image
    control_hz: 30
    physics_hz: 240
    max_steps: 480
    small_cube_size: 0.05
    big_cube_size: 0.09
    big_cube_xy: [0.5, 0.0]
    big_cube_jitter: 0.0    # m; > 0 moves the target cube per episode (moved-target scenes: 0.08)
    push_distance: [0.0, 0.0]   # m (min, max); pushed-cube scenes [0.04, 0.06]: the cube shifted once the hand is near
    push_trigger: 0.10      # m: grasp frame to cube distance that triggers the push
    wrist_camera: false     # true: a camera on the hand, /wrist_camera/image_raw (the cube's yaw and position)
    wrist_image_size: 64
    region_x: [0.32, 0.68]
    region_y: [-0.28, 0.28]
    min_cube_distance: 0.14
    max_yaw_deg: 45.0
    friction: 1.0
    shadows: false
    low_poly: true
expert_node:
  ros__parameters:
    speed: 0.35
    slow_speed: 0.12
    target_noise_std: 0.0
    waypoint_noise_std: 0.0
    joint_noise_std: 0.0
    excursion_prob: 0.0
    randomize_noise: false
    seed: 0
