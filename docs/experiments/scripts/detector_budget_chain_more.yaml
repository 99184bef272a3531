# detector_budget_chain.yaml's comparison for the image chain's other consumers of the detector: keypoint_frame
# (visual MPC through the learned dynamics) and behaviour cloning, 100 development scenes each (20000..):
#   ./visirl pipeline --config docs/experiments/scripts/detector_budget_chain_more.yaml --out OUT --keypoint-iterations N
costs: [keypoint_frame]
points_costs: []
airl_minutes: 0
eval_seed: 20000
eval_episodes: 1
headline_policies: [irl:keypoint_frame, bc]
headline_episodes: 100
eval_scenes: []
points_eval_scenes: []
ablation_cost: ""
