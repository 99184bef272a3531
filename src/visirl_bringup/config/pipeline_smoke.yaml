# ./visirl pipeline --config src/visirl_bringup/config/pipeline_smoke.yaml --out runs/smoke
# Every stage of the main job at toy sizes (a few minutes on 2 cores): checks that the chain runs end to end,
# learns nothing worth evaluating. The pipeline's tests run it. Fields not given keep PipelineConfig's defaults.
costs: [weighted, time_dependent, rbf, relational, task_frame, keypoint_frame, keypoint_frame_weighted,
        keypoint_frame_time_dependent]
points_costs: [points_frame, points_frame_weighted, points_frame_time_dependent]
points_dynamics_iterations: 10
points_irl_iterations: 3
points_eval_scenes: []
demos: 2
heldout_demos: 1
explore_episodes: 2
image_size: 64
num_keypoints: 4
keypoint_iterations: 10
dynamics_iterations: 10
irl_iterations: 3
fm_iterations: 2
bc_iterations: 10
eval_episodes: 1
headline_episodes: 1
ablation_episodes: 1
threads: 1
airl_minutes: 2.0
airl: [steps=24, episode_steps=12, seed_steps=12, pretrain_iterations=10, model_pretrain_iterations=2,
       batch_size=16, eval_episodes=1, eval_steps=6]
airl_observation: [cube=false, keypoints=true, joints=true, mirror=false]   # 2 demos: too few to locate the cube
eval_max_steps: 180          # the expert places in 150 steps; the untrained policies' episodes end sooner
