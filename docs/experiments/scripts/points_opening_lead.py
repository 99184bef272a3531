"""Success of a points policy on scenes SEED..SEED+N-1 with the cost's opening_lead set to each value given.

Usage (in `eval "$(./visirl env)"`): python docs/experiments/scripts/points_opening_lead.py MODELS DEMOS COST LEADS SEED N [SCENES]
e.g. ... runs/rgbd3/m1 runs/rgbd3/demos points_frame_weighted -1,0 100 30
"""
import sys, json, torch
from pathlib import Path
torch.set_num_threads(1)
from visirl_bringup.pipeline import PipelineConfig
from visirl_bringup.policy_registry import make_policy
from visirl_bringup.evaluate import run_episodes
from visirl_perception.train import load_detector, sim_config_for
models = Path(sys.argv[1]); demos = Path(sys.argv[2]); cost = sys.argv[3]
leads = [int(x) for x in sys.argv[4].split(",")]
seed0, n = int(sys.argv[5]), int(sys.argv[6])
scenes = sys.argv[7] if len(sys.argv) > 7 else "default"
mpc = PipelineConfig().mpc_for(f"irl:{cost}")
sim = sim_config_for(load_detector(models / "keypoints.safetensors")).with_scenes(scenes)
pol = make_policy(f"irl:{cost}", models, demos, mpc, sim)
out = {}
for lead in leads:
    pol.cost.opening_lead = lead
    res = run_episodes(pol, range(seed0, seed0 + n), sim, progress=False)
    ok = [r.seed for r in res if r.success]
    out[lead] = ok
    print(f"lead {lead}: {len(ok)}/{n}", flush=True)
print(json.dumps(out))
