"""The cameras' calibration (no simulator): what a calibrated rig knows about its cameras.

- `SceneCamera`: a fixed camera as a look-at pinhole (eye, target, vertical field of view), with the OpenGL view
  and projection matrices the renderer uses, the pinhole intrinsics K of a square image, and projection of
  base-frame points to pixels (u right, v down).
- `WristCamera`: the eye-in-hand camera: its mount on the hand and its field of view; a pixel's ray cast onto a
  horizontal plane, given the grasp frame's pose by forward kinematics.
- Angles of a square object (defined mod 90 deg) seen in the wrist image, turned into the base frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

QUARTER = math.pi / 2


@dataclass(frozen=True)
class SceneCamera:
    """A fixed camera looking from `eye` at `target` (m, base frame), z up, with a square image."""

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    fov_deg: float
    """Vertical field of view (degrees)."""
    near: float = 0.05
    far: float = 4.0

    def view_matrix(self) -> np.ndarray:
        """(4, 4) base frame -> camera (OpenGL: x right, y up, looking down -z)."""
        eye, target = np.asarray(self.eye, float), np.asarray(self.target, float)
        f = target - eye
        f /= np.linalg.norm(f)
        s = np.cross(f, [0.0, 0.0, 1.0])
        s /= np.linalg.norm(s)
        u = np.cross(s, f)
        m = np.eye(4)
        m[0, :3], m[1, :3], m[2, :3] = s, u, -f
        m[:3, 3] = -m[:3, :3] @ eye
        return m

    def projection_matrix(self, aspect: float = 1.0) -> np.ndarray:
        """(4, 4) OpenGL perspective projection (camera -> clip coordinates)."""
        t = 1.0 / math.tan(math.radians(self.fov_deg) / 2)
        n, f = self.near, self.far
        return np.array([[t / aspect, 0, 0, 0], [0, t, 0, 0], [0, 0, (f + n) / (n - f), 2 * f * n / (n - f)],
                         [0, 0, -1, 0]])

    def intrinsics(self, size: int) -> np.ndarray:
        """(3, 3) pinhole K of a size x size image (px; sensor_msgs/CameraInfo's k)."""
        fpx = size / 2 / math.tan(math.radians(self.fov_deg) / 2)
        return np.array([[fpx, 0, size / 2], [0, fpx, size / 2], [0, 0, 1.0]])

    def project(self, points: np.ndarray, size: int) -> np.ndarray:
        """Base-frame points (N, 3) m -> (N, 2) pixels (u right, v down) of a size x size image."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        clip = (self.projection_matrix() @ self.view_matrix() @ np.c_[pts, np.ones(len(pts))].T).T
        ndc = clip[:, :2] / clip[:, 3:4]
        return np.stack([(ndc[:, 0] + 1) / 2 * size, (1 - ndc[:, 1]) / 2 * size], axis=1)


@dataclass(frozen=True)
class WristCamera:
    """The wrist camera's calibration (the simulator's SimConfig.wrist_fov_deg, wrist_offset; the image size comes
    with the image): a pinhole looking along the grasp frame's z axis from `offset` in the hand frame, image 'up'
    along the hand's x axis."""

    fov_deg: float = 70.0
    offset: tuple[float, float, float] = (0.06, 0.0, 0.0)
    hand_to_grasp: float = 0.105
    """m from the hand to the grasp frame along z (panda_grasptarget)."""
    cube_plane: float = 0.035
    """m: the height at which the ray through the cube pixels' centroid is cut: the silhouette holds the top face
    (at 5 cm) and the visible sides, so its centre lies below the top. Chosen on 30 development frames (wrist
    rotated at random above the cube, seeds 52000-52029) against the simulator's poses, a calibration a real
    set-up makes once: 0.035 gave 0.30 cm median error, the top face's 0.05 gave 0.50 cm."""

    @classmethod
    def from_sim(cls, sim) -> "WristCamera":
        return cls(float(sim.wrist_fov_deg), tuple(float(v) for v in sim.wrist_offset))

    def ground_point(self, grasp_frame: np.ndarray, uv, size: int, height: float) -> np.ndarray | None:
        """(x, y) m where the ray through pixel uv (u right, v down) of a size x size image meets the plane
        z = height, for the grasp frame's pose (4, 4) in the base frame; None if the ray misses it."""
        t = np.asarray(grasp_frame, dtype=np.float64)
        rot = t[:3, :3]
        eye = t[:3, 3] - self.hand_to_grasp * rot[:, 2] + rot @ np.asarray(self.offset)
        f, up = rot[:, 2], rot[:, 0]
        side = np.cross(f, up)
        side /= np.linalg.norm(side)
        cam_up = np.cross(side, f)
        k = math.tan(math.radians(self.fov_deg) / 2)
        x = (2 * uv[0] / size - 1) * k
        y = (1 - 2 * uv[1] / size) * k
        ray = f + x * side + y * cam_up
        if abs(ray[2]) < 1e-9:
            return None
        s = (height - eye[2]) / ray[2]
        return None if s <= 0 else (eye + s * ray)[:2]


def world_yaw(angle: float, hand_yaw: float) -> float:
    """The cube's yaw in [-pi/4, pi/4) (mod 90 deg) from an image angle and the hand's yaw (rad)."""
    return wrap_quarter(hand_yaw - angle)


def wrap_quarter(a):
    """Angles (rad) wrapped into [-pi/4, pi/4): a square's yaw is defined mod 90 deg."""
    return (np.asarray(a) + QUARTER / 2) % QUARTER - QUARTER / 2
