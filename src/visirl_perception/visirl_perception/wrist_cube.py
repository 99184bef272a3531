"""The small cube seen by the wrist camera (no rclpy, no learning): its yaw from the minimum-area rectangle of its
pixels, its position from their centroid through the camera's calibration.

The scene camera cannot tell the yaw: the 5 cm cube is ~4 px wide at 96 px. The wrist camera
(SimConfig.wrist_camera, on the hand, looking along the grasp direction) sees it from above at 30-500 px before
the grasp. Its pixels are found by colour (the cube is the scene's only red object: a prior about the object,
as a real system would have for a known part), and the yaw mod 90 deg is the angle of the smallest rectangle
around them (rotating calipers over 0.5 deg steps). An image angle becomes a world yaw through the hand's own
yaw (forward kinematics): yaw = hand_yaw - image_angle (mod 90 deg), for a camera whose image 'up' is the hand's
x axis (`visirl_sim.panda_env.PandaPickPlaceEnv.render_wrist`). The centroid of the pixels, cast as a ray from
the calibrated camera (visirl_description.cameras.WristCamera: its mount on the hand and its field of view, what
a real eye-in-hand set-up is calibrated for; the hand's pose by forward kinematics) onto the plane of the cube's
top face, gives its xy. Labels (the simulator's cube pose) are used only to measure both (`./visirl bench wrist`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

@dataclass(frozen=True)
class YawConfig:
    """The colour test and the limits of one wrist-image yaw estimate."""

    red_min: float = 0.45
    """A cube pixel's red channel is above this (0-1)..."""
    other_max: float = 0.3
    """... and its green and blue channels below this."""
    min_pixels: int = 60
    """Fewer cube pixels than this: no estimate (the cube too far or mostly out of view)."""
    step_deg: float = 0.5
    """Angular step of the rectangle search (degrees)."""

    def __post_init__(self) -> None:
        if not (0 < self.red_min <= 1 and 0 <= self.other_max < 1 and self.min_pixels >= 4
                and 0 < self.step_deg <= 10):
            raise ValueError("YawConfig: 0 < red_min <= 1, 0 <= other_max < 1, min_pixels >= 4, 0 < step_deg <= 10")


def cube_mask(rgb: np.ndarray, cfg: YawConfig = YawConfig()) -> np.ndarray:
    """(H, W) bool: the cube's pixels in an (H, W, 3) uint8 image."""
    f = np.asarray(rgb, dtype=np.float32) / 255.0
    return (f[..., 0] > cfg.red_min) & (f[..., 1] < cfg.other_max) & (f[..., 2] < cfg.other_max)


def _whole_cube(rgb: np.ndarray, cfg: YawConfig) -> tuple[np.ndarray | None, int]:
    """(the cube's pixel mask, or None when fewer than min_pixels are seen or they touch the image border; their
    number)."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"wrist image: expected an (H, W, 3) image, got {rgb.shape}")
    mask = cube_mask(rgb, cfg)
    n = int(mask.sum())
    if n < cfg.min_pixels or mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any():
        return None, n
    return mask, n


def image_angle(rgb: np.ndarray, cfg: YawConfig = YawConfig()) -> tuple[float | None, int]:
    """(angle in [0, pi/2) of the cube's minimum-area rectangle in image coordinates (u right, v down), or None,
    and the number of cube pixels). None when fewer than min_pixels are seen or they touch the image border
    (the cube partly out of view)."""
    mask, n = _whole_cube(rgb, cfg)
    if mask is None:
        return None, n
    v, u = np.nonzero(mask)
    centre = np.array([u.mean() + 0.5, v.mean() + 0.5])  # of all the pixels' corners
    # The smallest rectangle around the pixels' corners is the one around their convex hull, whose vertices lie
    # among each row's outermost corners: 4 per row instead of 4 per pixel (a cube close to the camera covers
    # hundreds of pixels; this search ran on every decision before the grasp).
    rows = np.flatnonzero(mask.any(1))
    inside = mask[rows]
    left = inside.argmax(1)
    right = inside.shape[1] - inside[:, ::-1].argmax(1)  # one past the last pixel: its right edge
    corners = np.concatenate([np.stack([x, rows + b], 1) for x in (left, right) for b in (0, 1)]).astype(np.float64)
    corners -= centre
    th = np.radians(np.arange(0.0, 90.0, cfg.step_deg))
    c, s = np.cos(th), np.sin(th)
    x = corners[:, :1] * c + corners[:, 1:] * s
    y = corners[:, 1:] * c - corners[:, :1] * s
    area = (x.max(0) - x.min(0)) * (y.max(0) - y.min(0))
    return float(th[int(np.argmin(area))]), n


def centroid(rgb: np.ndarray, cfg: YawConfig = YawConfig()) -> tuple[np.ndarray | None, int]:
    """((u, v) px, the centre of the cube's pixels, or None; their number), None as for image_angle."""
    mask, n = _whole_cube(rgb, cfg)
    if mask is None:
        return None, n
    v, u = np.nonzero(mask)
    return np.array([u.mean() + 0.5, v.mean() + 0.5]), n
