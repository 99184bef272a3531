# Parameters of mpc_node and trainer_node (ROS 2 params file):
#   ./visirl run visirl_planner mpc_node --ros-args --params-file src/visirl_bringup/config/planner.yaml
# Every MpcConfig / IrlConfig field is a parameter (documented in visirl_planner/config.py); the paths
# below are those `./visirl pipeline` writes.
mpc_node:
  ros__parameters:
    dynamics: runs/pipeline/models/dynamics.safetensors
    cost: keypoint_goal            # a hand-written cost; or set cost_checkpoint to a learned one
    cost_checkpoint: ""            # e.g. runs/pipeline/models/irl_rbf.safetensors (irl_task_frame: set iterations 30, lr 0.02, max_finger_step 0.08)
    goal: runs/goal.npz            # ./visirl goal --demo runs/pipeline/data/demos ... (all demos: nearest is used)
    goal_mode: relative
    step_mode: timer               # timer (live robot) | sim_steps (lockstep simulator, ./visirl eval --ros)
    control_per_step: 6            # sim_steps: simulator steps per 5 Hz decision
    rate_hz: 5.0
    stale_after: 0.5
    threads: 1
    planner: gradient              # gradient | cem
    horizon: 10
    iterations: 8
    lr: 0.01
    optimizer: adam                # adam | gd | ngd (normalised gradient steps)
    warm_start_commands: true      # warm-start with the last plan's absolute commands (what the arm did not reach stays planned)
    hold_tolerance: 0.01           # phase stopping at goals with gates (task_frame's grasp and release), m
    max_retries: 2                 # task_frame: after a missed grasp, back to the start pose and try again
trainer_node:
  ros__parameters:
    demos: [runs/pipeline/data/demos]
    held_out: [runs/pipeline/data/heldout_demos]
    calibration: [""]              # task_frame's cube locator: further episodes beside the demos, e.g. [runs/pipeline/data/heldout_demos]
    keypoints: runs/pipeline/models/keypoints.safetensors
    dynamics: runs/pipeline/models/dynamics.safetensors
    output: runs/trainer/irl_rbf.safetensors
    cost: rbf
    iterations: 5000               # the paper's; success against the count: docs/benchmarks.md#irl-curve
    inner_optimizer: gd            # gd (the paper's) | ngd
    joint_loss_weight: 0.0         # > 0: the arm joints' error in L_IRL too
    exit_when_done: true
