"""Differentiable forward kinematics of the Panda in torch (no rclpy, no PyBullet stepping).

What a real robot knows about itself: its kinematic chain, read from the same URDF the simulator loads
(`panda_joint1..7`, then the fixed `panda_joint8`, `panda_hand_joint` and `panda_grasptarget_hand`).
`PandaFK()(q)` maps joint states (..., >=7) to the grasp frame (between the fingertips): its position (..., 3) m
and its z axis (..., 3) (pointing down for a top-down grasp). Used by the task-frame cost, so that a plan's
joints can be scored in Cartesian space and differentiated; visirl_sim's tests check it against PyBullet's FK.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import torch
from torch import nn

from visirl_description.panda import urdf_path

ARM_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
TIP_JOINTS = ["panda_joint8", "panda_hand_joint", "panda_grasptarget_hand"]


def _origin(joint) -> tuple[list[float], list[float]]:
    o = joint.find("origin")
    if o is None:
        return [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
    return [float(v) for v in o.get("xyz", "0 0 0").split()], [float(v) for v in o.get("rpy", "0 0 0").split()]


def _transform(xyz, rpy) -> torch.Tensor:
    """4x4 homogeneous transform of a URDF origin (rotation R = Rz(yaw) Ry(pitch) Rx(roll))."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rot = [[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
           [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
           [-sp, cp * sr, cp * cr]]
    t = torch.eye(4, dtype=torch.float64)
    t[:3, :3] = torch.tensor(rot, dtype=torch.float64)
    t[:3, 3] = torch.tensor(xyz, dtype=torch.float64)
    return t


def panda_chain(urdf: str | Path | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """(7, 4, 4) joint origins of panda_joint1..7 and the (4, 4) fixed transform from link 7 to the grasp
    frame, from the URDF (default: the one the simulator loads). Every arm joint turns about its local z."""
    if urdf is None:
        urdf = urdf_path()
    root = ET.parse(str(urdf)).getroot()
    joints = {j.get("name"): j for j in root.findall("joint")}
    missing = [n for n in ARM_JOINTS + TIP_JOINTS if n not in joints]
    if missing:
        raise ValueError(f"{urdf}: not a Panda URDF (no joint {missing[0]})")
    for n in ARM_JOINTS:
        axis = joints[n].find("axis")
        if axis is None or [float(v) for v in axis.get("xyz").split()] != [0.0, 0.0, 1.0]:
            raise ValueError(f"{urdf}: joint {n} does not turn about z")
    origins = torch.stack([_transform(*_origin(joints[n])) for n in ARM_JOINTS])
    tip = torch.eye(4, dtype=torch.float64)
    for n in TIP_JOINTS:
        tip = tip @ _transform(*_origin(joints[n]))
    return origins, tip


def frame_yaw(frame):
    """(...,) rad: the heading of a pose's x axis in the ground plane, from (..., 4, 4) (torch or numpy)."""
    atan2 = torch.atan2 if isinstance(frame, torch.Tensor) else np.arctan2
    return atan2(frame[..., 1, 0], frame[..., 0, 0])


class PandaFK(nn.Module):
    """q (..., >=7) rad -> (grasp-frame position (..., 3) m, its z axis (..., 3)); differentiable in q."""

    def __init__(self, urdf: str | Path | None = None):
        super().__init__()
        origins, tip = panda_chain(urdf)
        self.register_buffer("origins", origins.float(), persistent=False)
        self.register_buffer("tip", tip.float(), persistent=False)

    def forward(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        t = self.frame(q)
        return t[..., :3, 3], t[..., :3, 2]

    def yaw(self, q: torch.Tensor) -> torch.Tensor:
        """(...,) rad: the heading of the grasp frame's x axis in the ground plane (the hand's yaw; the fingers
        close along its y axis)."""
        return frame_yaw(self.frame(q))

    def frame(self, q: torch.Tensor) -> torch.Tensor:
        """(..., 4, 4) the grasp frame's pose in the robot base frame."""
        q = q[..., :7]
        c, s = torch.cos(q), torch.sin(q)
        zero, one = torch.zeros_like(c), torch.ones_like(c)
        # Rz(q_i) for every joint: (..., 7, 4, 4)
        rz = torch.stack([c, -s, zero, zero, s, c, zero, zero, zero, zero, one, zero, zero, zero, zero, one],
                         dim=-1).reshape(*q.shape, 4, 4)
        local = self.origins.to(q.dtype) @ rz
        t = local[..., 0, :, :]
        for i in range(1, 7):
            t = t @ local[..., i, :, :]
        return t @ self.tip.to(q.dtype)
