# ./visirl pipeline --config src/visirl_bringup/config/pipeline_two_views.yaml --out runs/pipeline2
# The main job with two telephoto cameras side by side (README, "Perception"): keypoints that fix 3D
# positions. Fields not given here keep PipelineConfig's defaults (src/visirl_bringup/config/pipeline.yaml); flags override.
camera_views: 2
num_keypoints: 20            # 10 per view
keypoint_batch_size: 8       # frame pairs of two views: the step costs what 16 one-view pairs do
keypoint_model:              # finer heatmaps (a cell is 2 px) at half the channels: faster than the default net
  - heatmap_stride=2
  - channels=16
  - gaussian_std=0.04
foreground_weight: 5.0       # pixels that differ from the median frame count 6x (the small cube matters more)
explore_big_cube_jitter: 0.08   # the target cube moves between exploration episodes: it gets keypoints
sim:                         # both cameras 5x as far as the default one, 7 deg field of view (nearly affine)
  - camera_eye=[4.42,4.65,3.8]
  - camera2_eye=[4.42,-4.9,3.8]
  - camera_target=[0.5,0.0,0.12]
  - camera2_target=[0.5,0.0,0.12]
  - camera_fov_deg=7
  - camera_far=12
