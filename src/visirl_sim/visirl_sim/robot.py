"""The Franka Panda as PyBullet loads it: its joint and link indices, the low-poly URDF, and PyBullet's own IK / FK.

The robot's description (joint names, the command convention, limits, home and rest poses) is
visirl_description.panda, which needs no simulator.
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
from pathlib import Path

import numpy as np
import pybullet as pb
from pybullet_utils.bullet_client import BulletClient

from visirl_description.panda import ARM_LOWER, ARM_UPPER, REST_POSE, urdf_path
from visirl_sim._quiet import quiet_c_output

ARM_INDICES = list(range(7))
FINGER_INDICES = [9, 10]
GRASP_LINK = 11  # panda_grasptarget: between the fingertips, 0.105 m below the hand
HAND_LINK = 8  # panda_hand: the wrist camera's mount
# The Panda's visible links (panda_link1..7, panda_hand, both fingers; visirl_description.panda.ARM_LINK_NAMES).
ARM_LINKS = (0, 1, 2, 3, 4, 5, 6, 8, 9, 10)

_LINK_COLORS = {  # visual colours of the low-poly model, by link name
    "panda_hand": (0.25, 0.25, 0.28, 1.0),
    "panda_leftfinger": (0.15, 0.15, 0.15, 1.0),
    "panda_rightfinger": (0.15, 0.15, 0.15, 1.0),
}
_DEFAULT_LINK_COLOR = (0.92, 0.92, 0.92, 1.0)


def panda_urdf(low_poly: bool) -> str:
    """Path of the Panda URDF: the pybullet_data one, or a low-poly copy (collision meshes as visuals).

    The copy is written once per content into the temp folder (atomically), with absolute mesh paths.
    """
    original = urdf_path()
    data = original.parent
    if not low_poly:
        return str(original)
    text = original.read_text()
    text = text.replace("package://meshes/visual/", "package://meshes/collision/")
    text = text.replace("package://meshes/", f"{data}/meshes/")
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    path = Path(tempfile.gettempdir()) / f"visirl-panda-lowpoly-{digest}.urdf"
    if not path.exists():
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    return str(path)


def load_panda(client: BulletClient, low_poly: bool, friction: float) -> int:
    """Load the Panda at the origin with fixed base, coupled fingers and the given finger friction."""
    robot = client.loadURDF(panda_urdf(low_poly), basePosition=[0, 0, 0], useFixedBase=True,
                            flags=pb.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT)
    # PyBullet ignores the URDF's <mimic>: couple the fingers with a gear constraint, otherwise the cube
    # sits ~1 cm off-centre in the grip (measured: placement error 10 mm instead of 1.3 mm).
    gear = client.createConstraint(robot, FINGER_INDICES[0], robot, FINGER_INDICES[1], pb.JOINT_GEAR,
                                   [1, 0, 0], [0, 0, 0], [0, 0, 0])
    client.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=50)
    for j in FINGER_INDICES:
        client.changeDynamics(robot, j, lateralFriction=friction, spinningFriction=0.01)
    if low_poly:  # collision meshes carry no materials: light links, a dark hand and fingers
        for j in range(-1, client.getNumJoints(robot)):
            name = client.getJointInfo(robot, j)[12].decode() if j >= 0 else "panda_link0"
            client.changeVisualShape(robot, j, rgbaColor=_LINK_COLORS.get(name, _DEFAULT_LINK_COLOR))
    return robot


def connect() -> BulletClient:
    """A new PyBullet client in DIRECT mode (no GUI), without the banner PyBullet prints."""
    with quiet_c_output():
        return BulletClient(connection_mode=pb.DIRECT)


def top_down_quaternion(yaw: float) -> list[float]:
    """Orientation of the grasp frame pointing straight down, rotated by `yaw` (rad) about world z."""
    return list(pb.getQuaternionFromEuler([math.pi, 0.0, yaw]))


class PandaKinematics:
    """Inverse and forward kinematics of the Panda on its own PyBullet client (no physics stepping).

    What a real robot's IK solver would be: given measured joints and a desired grasp-frame pose, it
    returns arm joint targets. Deterministic: the solver is seeded with the given joint state each call.
    """

    def __init__(self) -> None:
        self.client = connect()
        self.robot = self.client.loadURDF(panda_urdf(True), useFixedBase=True)
        self._lower = list(ARM_LOWER) + [0.0, 0.0]
        self._upper = list(ARM_UPPER) + [0.04, 0.04]
        self._ranges = [u - l for l, u in zip(self._lower, self._upper)]

    def _set(self, q: np.ndarray) -> None:
        for i, v in zip(ARM_INDICES, q[:7]):
            self.client.resetJointState(self.robot, i, float(v))

    def ik(self, q_current: np.ndarray, position, yaw: float, iterations: int = 30) -> np.ndarray:
        """Arm joints (7,) that put the grasp frame at `position` (m) pointing down with `yaw` (rad)."""
        self._set(q_current)
        sol = self.client.calculateInverseKinematics(
            self.robot, GRASP_LINK, list(map(float, position)), top_down_quaternion(yaw),
            lowerLimits=self._lower, upperLimits=self._upper, jointRanges=self._ranges, restPoses=REST_POSE,
            maxNumIterations=iterations, residualThreshold=1e-5,
        )
        return np.clip(np.asarray(sol[:7]), ARM_LOWER, ARM_UPPER)

    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grasp-frame position (3,) m and quaternion (4,) xyzw for arm joints q (7,)."""
        self._set(q)
        state = self.client.getLinkState(self.robot, GRASP_LINK, computeForwardKinematics=True)
        return np.asarray(state[4]), np.asarray(state[5])

    def link_positions(self, q: np.ndarray, links=ARM_LINKS) -> np.ndarray:
        """World positions (L, 3) m of the links' centres of mass for joints q (7 arm, or 9 with the fingers)."""
        self._set(q)
        if len(q) >= 9:
            for j, v in zip(FINGER_INDICES, q[7:9]):
                self.client.resetJointState(self.robot, j, float(v))
        return np.asarray([self.client.getLinkState(self.robot, i, computeForwardKinematics=True)[0]
                           for i in links])

    def close(self) -> None:
        self.client.disconnect()
