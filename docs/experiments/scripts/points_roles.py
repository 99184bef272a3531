"""The keypoint roles a points policy found, and every keypoint lifted on three scenes beside the cube's true position.

Usage: python docs/experiments/scripts/points_roles.py MODELS DEMOS COST
"""
import sys

import numpy as np
from pathlib import Path
from visirl_bringup.pipeline import PipelineConfig
from visirl_bringup.policy_registry import make_policy
from visirl_bringup.evaluate import sim_for
from visirl_perception.train import load_detector, sim_config_for
from visirl_sim.panda_env import PandaPickPlaceEnv
models, demos, cost = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3]
mpc = PipelineConfig().mpc_for(f"irl:{cost}")
sim = sim_config_for(load_detector(models / "keypoints.safetensors"))
pol = make_policy(f"irl:{cost}", models, demos, mpc, sim)
c = pol.cost
print("roles cube", c.cube, "target", c.target, "hand", c.hand, "mask", c.mask.tolist())
sim = sim_for(pol, sim)
env = PandaPickPlaceEnv(sim)
for seed in (100, 101, 102):
    obs = env.reset(seed)
    z = pol.observed_keypoints(obs)
    pr = env.privileged()
    print("seed", seed, "cube", np.round(pr.small_cube_pose[:3], 3), "grip", np.round(pr.gripper_pose[:3], 3), "target", np.round(pr.big_cube_pose[:3], 3))
    for k in range(len(z)):
        print("  kp", k, np.round(z[k], 3), "d_cube %.1f cm" % (100 * np.linalg.norm(z[k] - pr.small_cube_pose[:3])))
