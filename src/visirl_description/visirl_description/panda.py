"""The Franka Panda's description (no simulator): joint layout, command convention, limits and poses.

Joint command convention (what /joint_commands carries, ros2_control forward position controller style):
8 values = 7 arm joint positions (rad, panda_joint1..7) + 1 finger position (m, 0 = closed .. 0.04 = open,
each finger; both move together). A 9-value command (both fingers) is accepted; the fingers are averaged.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

#: The robot's base frame (the URDF's root link, at the world origin): the frame of 3D keypoints and of the
#: cameras' poses on /tf.
BASE_FRAME = "panda_link0"
ARM_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
FINGER_JOINTS = ["panda_finger_joint1", "panda_finger_joint2"]
#: Names of the joint-state vector (9 values: arm + both fingers), as published on /joint_states.
JOINT_NAMES = ARM_JOINTS + FINGER_JOINTS
#: Names of the command vector (8 values: arm + one finger position for both).
COMMAND_NAMES = ARM_JOINTS + ["panda_finger_joint1"]
#: The Panda's visible links (panda_link1..7, panda_hand, both fingers), as the perception bench names them.
ARM_LINK_NAMES = ("link1", "link2", "link3", "link4", "link5", "link6", "link7", "hand", "left_finger",
                  "right_finger")

# From panda.urdf (radians, rad/s; fingers in m, m/s).
ARM_LOWER = np.array([-2.9671, -1.8326, -2.9671, -3.1416, -2.9671, -0.0873, -2.9671])
ARM_UPPER = np.array([2.9671, 1.8326, 2.9671, 0.0, 2.9671, 3.8223, 2.9671])
ARM_VEL_LIMIT = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
ARM_EFFORT = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
FINGER_LOWER, FINGER_UPPER, FINGER_VEL_LIMIT = 0.0, 0.04, 0.2
FINGER_OPEN = FINGER_UPPER
"""m per finger, fully open."""
COMMAND_LOWER = np.concatenate([ARM_LOWER, [FINGER_LOWER]])
COMMAND_UPPER = np.concatenate([ARM_UPPER, [FINGER_UPPER]])
COMMAND_VEL_LIMIT = np.concatenate([ARM_VEL_LIMIT, [FINGER_VEL_LIMIT]])

#: Arm joints at reset (rad): the gripper above the workspace, pointing down (SimConfig.home_joints' default).
HOME_JOINTS = (0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785)
#: IK null-space rest pose (arm + both fingers): elbow up, hand pointing down.
REST_POSE = [*HOME_JOINTS, 0.02, 0.02]


def urdf_path() -> Path:
    """The Panda URDF the kinematic chain is read from: the one the simulator loads (pybullet_data's franka_panda,
    located without importing anything)."""
    spec = importlib.util.find_spec("pybullet_data")
    if spec is None or not spec.origin:
        raise FileNotFoundError("the Panda URDF: package pybullet_data is not installed (requirements.txt)")
    return Path(spec.origin).parent / "franka_panda" / "panda.urdf"


def clamp_command(cmd: np.ndarray) -> tuple[np.ndarray, bool]:
    """Clamp an 8-value command to the joint position limits; returns (clamped, whether anything changed)."""
    clamped = np.clip(cmd, COMMAND_LOWER, COMMAND_UPPER)
    return clamped, bool(np.any(clamped != cmd))


def normalize_command(cmd) -> np.ndarray:
    """An 8- or 9-value joint command as an 8-value float array; ValueError for anything else."""
    arr = np.asarray(cmd, dtype=np.float64).reshape(-1)
    if arr.size == 9:
        arr = np.concatenate([arr[:7], [0.5 * (arr[7] + arr[8])]])
    if arr.size != 8:
        raise ValueError(f"a joint command needs 8 values (7 arm + finger) or 9 (7 arm + 2 fingers), got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("joint command contains NaN or inf")
    return arr
