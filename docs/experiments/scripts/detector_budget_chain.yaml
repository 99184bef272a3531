# The pipeline's chains downstream of a detector trained with fewer steps, on development scenes (20000..):
#   ./visirl pipeline --config docs/experiments/scripts/detector_budget_chain.yaml --out OUT --keypoint-iterations N
# OUT may hold a finished pipeline's recordings (data/, points/data/ and their stages/*.json records): they are
# then reused, not recorded again. Only what the headline rows need is trained: task_frame on the image chain,
# points_frame_weighted on the points chain; no airl, no ablation, one scene per baseline row.
costs: [task_frame]
points_costs: [points_frame_weighted]
airl_minutes: 0
eval_seed: 20000
eval_episodes: 1
headline_policies: [irl:task_frame, irl:points_frame_weighted]
headline_episodes: 100
eval_scenes: []
points_eval_scenes: []
ablation_cost: ""
