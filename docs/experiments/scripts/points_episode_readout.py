"""One episode of a points policy read decision by decision: progress, finger opening, the grasp frame's offset
from the cube (the simulator's poses, read here only to print them).

Usage: python docs/experiments/scripts/points_episode_readout.py MODELS DEMOS COST SEED OPENING_LEAD
"""
import sys, torch, numpy as np
from pathlib import Path
torch.set_num_threads(1)
from visirl_bringup.pipeline import PipelineConfig
from visirl_bringup.policy_registry import make_policy
from visirl_bringup.evaluate import sim_for
from visirl_perception.train import load_detector, sim_config_for
from visirl_sim.panda_env import PandaPickPlaceEnv
models, demos, cost, seed, lead = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3], int(sys.argv[4]), int(sys.argv[5])
mpc = PipelineConfig().mpc_for(f"irl:{cost}")
sim = sim_config_for(load_detector(models / "keypoints.safetensors"))
pol = make_policy(f"irl:{cost}", models, demos, mpc, sim)
pol.cost.opening_lead = lead
sim = sim_for(pol, sim)
env = PandaPickPlaceEnv(sim)
obs = env.reset(seed)
pol.reset(obs)
for step in range(sim.max_steps):
    cmd = pol.act(obs)
    if step % 6 == 0:
        pr = env.privileged()
        g = pol.ctrl.goal
        prog = g.aim.get("progress") if g is not None and g.aim else None
        d = pr.gripper_pose[:3] - pr.small_cube_pose[:3]
        print(f"step {step:3d} prog {prog} open {pr.finger_opening:.3f} cmd_f {cmd[7]:.3f} "
              f"grip-cube xy {np.linalg.norm(d[:2])*100:.1f} dz {d[2]*100:.1f} cm cube z {pr.small_cube_pose[2]*100:.1f}", flush=True)
    obs, out = env.step(cmd)
    if out.done:
        print("done", out.success, out.reason, step)
        break
