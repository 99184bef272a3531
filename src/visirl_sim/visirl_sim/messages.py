"""Simulator observations <-> ROS messages (used by sim_node, expert_node and the dataset loader's tests)."""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Pose, TransformStamped
from sensor_msgs.msg import CameraInfo, JointState

from visirl_msgs.msg import PrivilegedState
from visirl_ros.convert import matrix_to_transform
from visirl_sim.config import SimConfig
from visirl_sim.panda_env import Privileged
from visirl_description.panda import BASE_FRAME, JOINT_NAMES

PRIVILEGED_BODIES = ("small_cube", "big_cube", "gripper")


def joint_state_msg(position: np.ndarray, velocity: np.ndarray, effort: np.ndarray) -> JointState:
    """JointState of the 9 Panda joints. Effort is always filled (applied motor forces), which also keeps
    the CDR free of the trailing padding that an empty last sequence gets from Fast CDR."""
    return JointState(name=list(JOINT_NAMES), position=np.asarray(position, float).tolist(),
                      velocity=np.asarray(velocity, float).tolist(), effort=np.asarray(effort, float).tolist())


def privileged_msg(p: Privileged) -> PrivilegedState:
    msg = PrivilegedState()
    msg.names = list(PRIVILEGED_BODIES)
    poses = []
    for arr in (p.small_cube_pose, p.big_cube_pose, p.gripper_pose):
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = map(float, arr[:3])
        pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = map(float, arr[3:])
        poses.append(pose)
    msg.poses = poses
    msg.pixel_u = [float(p.pixels[n][0]) for n in PRIVILEGED_BODIES]
    msg.pixel_v = [float(p.pixels[n][1]) for n in PRIVILEGED_BODIES]
    msg.finger_opening = float(p.finger_opening)
    return msg


def pose_array(msg: PrivilegedState, name: str) -> np.ndarray:
    """(7,) x y z qx qy qz qw of one body of a PrivilegedState message."""
    pose = msg.poses[list(msg.names).index(name)]
    return np.array([pose.position.x, pose.position.y, pose.position.z,
                     pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w])


def camera_transforms(config: SimConfig, frame_id: str, stamp) -> list[TransformStamped]:
    """The static transforms of the scene: world -> panda_link0 (the robot's base at the world origin) and
    panda_link0 -> `frame_id` (the first camera's optical frame: x right, y down, z forward; with two views the
    second is `frame_id`_2). What /tf_static carries, and all a detector knows of where its camera is."""

    def transform(parent: str, child: str, pose: np.ndarray) -> TransformStamped:
        t = TransformStamped(child_frame_id=child, transform=matrix_to_transform(pose))
        t.header.stamp, t.header.frame_id = stamp, parent
        return t

    out = [transform("world", BASE_FRAME, np.eye(4))]
    for view in range(config.camera_views):
        child = frame_id if view == 0 else f"{frame_id}_{view + 1}"
        out.append(transform(BASE_FRAME, child, config.scene_camera(view).optical_pose()))
    return out


def camera_info_msg(config: SimConfig, frame_id: str) -> CameraInfo:
    """Pinhole intrinsics of the square simulated camera (no distortion); with two views, of the first (left)
    one: the second has the same intrinsics, its pixels offset by image_size in u."""
    n = config.image_size
    k = config.scene_camera().intrinsics(n)
    info = CameraInfo()
    info.header.frame_id = frame_id
    info.width = info.height = n
    info.distortion_model = "plumb_bob"
    info.d = [0.0] * 5
    info.k = [float(v) for v in k.ravel()]
    info.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    info.p = [float(v) for v in np.c_[k, np.zeros(3)].ravel()]
    return info
