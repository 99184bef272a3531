"""The cameras' calibration (no simulator): what a calibrated rig knows about its cameras.

- `SceneCamera`: a fixed camera as a look-at pinhole (eye, target, vertical field of view), with the OpenGL view
  and projection matrices the renderer uses, the pinhole intrinsics K of a square image, and projection of
  base-frame points to pixels (u right, v down).
- `PinholeCamera`: a calibrated camera as ROS publishes it (CameraInfo's K, the optical frame's pose on /tf):
  back-projection of pixels with depth to base-frame points, and projection.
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

    def optical_pose(self) -> np.ndarray:
        """(4, 4) pose of the camera's optical frame in the base frame (REP 103 optical: x right, y down, z
        forward): what /tf holds for the camera, e.g. base_link -> camera_optical_frame."""
        return np.linalg.inv(OPTICAL_FROM_GL @ self.view_matrix())

    def pinhole(self, size: int) -> "PinholeCamera":
        """The calibration of a size x size image: intrinsics and optical-frame pose."""
        return PinholeCamera(self.intrinsics(size), self.optical_pose())

    def project(self, points: np.ndarray, size: int) -> np.ndarray:
        """Base-frame points (N, 3) m -> (N, 2) pixels (u right, v down) of a size x size image."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        clip = (self.projection_matrix() @ self.view_matrix() @ np.c_[pts, np.ones(len(pts))].T).T
        ndc = clip[:, :2] / clip[:, 3:4]
        return np.stack([(ndc[:, 0] + 1) / 2 * size, (1 - ndc[:, 1]) / 2 * size], axis=1)


OPTICAL_FROM_GL = np.diag([1.0, -1.0, -1.0, 1.0])
"""OpenGL camera axes (x right, y up, looking down -z) -> optical axes (x right, y down, z forward)."""


@dataclass(frozen=True, eq=False)
class PinholeCamera:
    """A calibrated camera as a ROS graph knows it: the intrinsics K of sensor_msgs/CameraInfo and the pose of
    its optical frame in the base frame from /tf. Pixels are continuous coordinates with pixel (i, j) covering
    [j, j + 1) x [i, i + 1) (the keypoint messages' convention; K's principal point at the image centre n / 2)."""

    k: np.ndarray
    """(3, 3) intrinsics (px)."""
    base_from_optical: np.ndarray
    """(4, 4) pose of the optical frame (x right, y down, z forward) in the base frame (m)."""

    def __post_init__(self) -> None:
        k, t = np.asarray(self.k, float), np.asarray(self.base_from_optical, float)
        if k.shape != (3, 3) or t.shape != (4, 4) or not (np.isfinite(k).all() and np.isfinite(t).all()):
            raise ValueError("PinholeCamera: k must be a finite (3, 3) and base_from_optical a finite (4, 4)")
        if k[0, 0] <= 0 or k[1, 1] <= 0:
            raise ValueError("PinholeCamera: focal lengths must be > 0")
        object.__setattr__(self, "k", k)
        object.__setattr__(self, "base_from_optical", t)

    def backproject(self, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) and depths (...) m along the optical axis -> (..., 3) base-frame points (m)."""
        uv, d = np.asarray(uv, np.float64), np.asarray(depth, np.float64)
        k = self.k
        x = (uv[..., 0] - k[0, 2]) / k[0, 0] * d
        y = (uv[..., 1] - k[1, 2]) / k[1, 1] * d
        cam = np.stack([x, y, d], axis=-1)
        t = self.base_from_optical
        return cam @ t[:3, :3].T + t[:3, 3]

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Base-frame points (..., 3) -> (pixels (..., 2), depth along the optical axis (...))."""
        t = np.linalg.inv(self.base_from_optical)
        cam = np.asarray(points, np.float64) @ t[:3, :3].T + t[:3, 3]
        z = cam[..., 2]
        uv = np.stack([cam[..., 0] / z * self.k[0, 0] + self.k[0, 2], cam[..., 1] / z * self.k[1, 1] + self.k[1, 2]],
                      axis=-1)
        return uv, z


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
