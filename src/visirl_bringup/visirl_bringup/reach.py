"""Closed-loop validation of visual MPC with a hand-written cost, before any IRL (no rclpy).

Task "reach above the cube": the goal is given as an image, as in visual MPC: the same scene rendered with
the arm placed (by IK) so that the gripper hovers `hover` m above the small cube. The goal image's keypoints
are the target of the `keypoint_goal` cost. The robot starts at home; each 0.2 s the controller sees the
camera's keypoints and the joint states and sends a joint command, held for 6 control steps. Success: the
gripper ends within `tolerance` of where the goal image shows it (privileged poses: measuring only).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch


@dataclass
class ReachResult:
    seed: int
    success: bool
    start_distance: float
    final_distance: float
    min_distance: float
    plan_ms: list[float] = field(default_factory=list)
    gripper: list[list[float]] = field(default_factory=list)


def goal_image(env, kin, hover: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rgb, arm joints, gripper position) with the arm at IK above the small cube; restores the scene."""
    from visirl_sim.expert import yaw_of_down_quaternion
    from visirl_sim.robot import ARM_INDICES

    priv = env.privileged()
    cube = priv.small_cube_pose[:3]
    home_q = np.asarray(env.config.home_joints)
    yaw = yaw_of_down_quaternion(kin.fk(home_q)[1])
    target = np.array([cube[0], cube[1], cube[2] + hover])
    q = home_q.copy()
    for _ in range(4):  # refine: each call starts from the last solution
        q = kin.ik(np.concatenate([q, [0.04, 0.04]]), target, yaw)
    c = env.client
    state = c.saveState()
    saved = [c.getJointState(env.robot, i)[0] for i in ARM_INDICES]
    for i, v in zip(ARM_INDICES, q):
        c.resetJointState(env.robot, i, float(v))
    rgb = env.render()[0]
    grip = env.privileged().gripper_pose[:3]
    for i, v in zip(ARM_INDICES, saved):
        c.resetJointState(env.robot, i, float(v))
    c.restoreState(state)
    c.removeState(state)
    return rgb, q, grip


def run_reach(dynamics, detector, cost_factory, mpc_cfg, seeds, steps: int = 40, hover: float = 0.12,
              tolerance: float = 0.03, image_size: int | None = None, progress: bool = True,
              ramp: bool = True, with_joints: bool = False) -> list[ReachResult]:
    """Closed-loop reach episodes, one per seed. with_joints: the goal also holds the goal pose's joints (for
    costs with a joint term)."""
    from tqdm import tqdm

    from visirl_perception.keypoint_net import images_to_tensor
    from visirl_planner.costs import Goal
    from visirl_planner.mpc import MpcController
    from visirl_description.actions import CommandRamp
    from visirl_sim.panda_env import PandaPickPlaceEnv
    from visirl_sim.robot import PandaKinematics

    from visirl_perception.train import sim_config_for

    sim = sim_config_for(detector)
    sim = sim.replace(image_size=image_size) if image_size else sim
    kin = PandaKinematics()
    results = []

    def detect(rgb):
        with torch.no_grad():
            return detector(images_to_tensor(rgb))[0].numpy()

    with PandaPickPlaceEnv(sim) as env:
        for seed in tqdm(seeds, desc="reach", unit="ep", disable=not progress):
            obs = env.reset(int(seed))
            rgb_goal, q_goal, goal_pos = goal_image(env, kin, hover)
            q_goal = np.concatenate([q_goal, [0.04, 0.04]])[None]
            goal = Goal(torch.from_numpy(detect(rgb_goal))[None], torch.from_numpy(q_goal) if with_joints else None)
            ctrl = MpcController(dynamics, cost_factory(), mpc_cfg, goal)
            start = float(np.linalg.norm(env.privileged().gripper_pose[:3] - goal_pos))
            r = ReachResult(int(seed), False, start, start, start)
            commands = CommandRamp(sim.downsample)
            commands.reset(obs.last_command)
            for _ in range(steps):
                cmd = ctrl.act(detect(obs.rgb), obs.joint_position)
                r.plan_ms.append(1000 * ctrl.last.seconds)
                commands.decide(cmd, ramp=ramp)
                for k in range(sim.downsample):
                    obs, _ = env.step(commands.command(k), render=k == sim.downsample - 1)
                grip = env.privileged().gripper_pose[:3]
                r.gripper.append(grip.tolist())
                r.min_distance = min(r.min_distance, float(np.linalg.norm(grip - goal_pos)))
            r.final_distance = float(np.linalg.norm(env.privileged().gripper_pose[:3] - goal_pos))
            r.success = r.final_distance <= tolerance
            results.append(r)
    kin.close()
    return results
