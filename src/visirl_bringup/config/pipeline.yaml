# ./visirl pipeline --config src/visirl_bringup/config/pipeline.yaml   (flags override; these are the defaults)
# Every field of visirl_bringup.pipeline.PipelineConfig; see `./visirl pipeline --help`.
seed: 0                    # first demo seed; exploration seed + 1000, held-out demos seed + 5000
demos: 20                  # expert demonstrations (the paper's 20)
heldout_demos: 20          # demos on other seeds: held-out IRL losses, task_frame's cube and target locators
heldout_big_cube_jitter: 0.08  # m; their target cube moves (within +-8 cm): the target locator's calibration
explore_episodes: 60       # noisy-expert episodes with held joint offsets (keypoints, dynamics)
explore_big_cube_jitter: 0.08  # m; the target cube moves between exploration episodes: a keypoint follows it
image_size: 96
camera_views: 1            # 2: a second camera beside the first (3D from keypoints; 2x render + detector cost)
sim: []                    # further SimConfig fields, FIELD=VALUE (camera poses, ...) for every recording and evaluation
num_keypoints: 10
keypoint_model: []         # further KeypointConfig fields, FIELD=VALUE (heatmap_stride=2, channels=16, ...)
keypoint_iterations: 2500
keypoint_batch_size: 16
foreground_weight: 0.0
keypoint_precision: auto  # bf16 where the CPU has AMX / AVX512-BF16 (~2.5x faster keypoint training), else fp32
device: cpu               # or cuda: the keypoint and dynamics trainings on a GPU (none needed)
dynamics_iterations: 3000
costs: [task_frame, keypoint_frame]   # costs on the image keypoints (also weighted, time_dependent, rbf, relational, ...)
points_costs: [points_frame, points_frame_weighted, points_frame_time_dependent]   # the paper's three on 3D keypoints (OUT/points; [] for none)
points_sim: ["render_depth=true", "camera_eye=[1.0,0.0,0.95]", "camera_target=[0.48,0.0,0.1]", camera_fov_deg=46.0]   # the points chain's RGB-D camera
points_expert: [action_space=cartesian, joint_offset_std=0, joint_noise_std=0, action_noise_std=0.3]   # its exploration: the expert in end-effector actions, noisy
points_dynamics_iterations: 4000
points_irl_iterations: 1000
points_irl: [outer_lr=0.01]   # further IrlConfig fields; the inner problem is points_frame_mpc's
points_eval_scenes: [moved_target]   # each points cost is also evaluated on these scene families
task_frame_calibration: [heldout_demos]   # data folders calibrating task_frame's cube locator beside the demos
task_frame_mpc: [iterations=30, lr=0.02, max_finger_step=0.08, track=true, wrist_position=true, grasp_yaw_weight=0.01]   # MpcConfig fields of the task_frame policy (it sees at every decision)
keypoint_frame_mpc: [iterations=10, lr=0.02, max_finger_step=0.08, horizon=4, wrist_yaw=true]   # MpcConfig fields of the keypoint_frame policy (visual MPC through the learned dynamics; wrist_yaw: the wrist camera squares the fingers)
points_frame_mpc: [horizon=8, iterations=8, lr=0.1]   # MpcConfig fields of the points_frame policies (3D keypoints, end-effector actions in [-1, 1]; their IRL plans the same way)
irl_iterations: 2000       # train irl's default is the paper's 5000
fm_iterations: 20
bc_iterations: 3000
airl_minutes: 4.0          # AIRL / TD-MPC training budget (wall clock); longer runs learn more (0: no airl stage)
airl: []                   # further AirlConfig fields, FIELD=VALUE (eval_episodes=5 ...; ./visirl train airl --help)
airl_observation: []       # ObservationConfig fields of the agent, FIELD=VALUE (cube=false: without the located cube)
eval_episodes: 30          # scenes per row of the baselines and other policies
eval_seed: 70000           # the report's scenes, kept out of development (tune on 20000.. with ./visirl eval)
headline_policies: [irl:task_frame, irl:points_frame_weighted, airl]   # with their scene families and airl's prior
headline_episodes: 100     # scenes per headline row
ablation_cost: points_frame_weighted   # the ablation table's cost (bench ablate's rows; "" for none)
ablation_episodes: 30      # scenes per ablation row
eval_max_steps: 480        # episode length of the evaluations (30 Hz steps; fewer for a quick smoke run)
eval_scenes: [moved_target, pushed_cube]   # task_frame is also evaluated on these scene families (rows of their own)
threads: 2
