# ./visirl pipeline --config config/pipeline_two_views.yaml --out runs/pipeline2
# The main job with two telephoto cameras side by side (README, "Perception"): keypoints that fix 3D
# positions. Fields not given here keep PipelineConfig's defaults (config/pipeline.yaml); flags override.
# Measured in session 8 (2 cores): 34 min wall with `--costs task_frame`; task_frame 27/30 on its scenes.
camera_views: 2
num_keypoints: 20            # 10 per view
keypoint_batch_size: 8       # frame pairs of two views: the step costs what 16 one-view pairs do
explore_big_cube_jitter: 0.08   # the target cube moves between exploration episodes: it gets keypoints
sim:                         # both cameras 2.5x as far as the default one, 15 deg field of view
  - camera_eye=[2.445,2.325,2.0]
  - camera2_eye=[2.445,-2.45,2.0]
  - camera_target=[0.47,0.0,0.2]
  - camera2_target=[0.47,0.0,0.2]
  - camera_fov_deg=15
  - camera_far=8
