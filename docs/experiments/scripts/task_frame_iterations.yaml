# task_frame's planner with half its Adam iterations (15 of 30) on development scenes (20000..), the rest as in
# detector_budget_chain.yaml (whose run of the same models is the 30-iteration row):
#   ./visirl pipeline --config docs/experiments/scripts/task_frame_iterations.yaml --out OUT
# OUT: a copy of a finished pipeline folder (its trainings are reused; only the evaluations run).
costs: [task_frame]
points_costs: []
airl_minutes: 0
eval_seed: 20000
eval_episodes: 1
headline_policies: [irl:task_frame]
headline_episodes: 100
eval_scenes: []
points_eval_scenes: []
ablation_cost: ""
task_frame_mpc: [iterations=15, lr=0.02, max_finger_step=0.08, track=true, wrist_position=true, grasp_yaw_weight=0.01]
