"""3D keypoints from an RGB-D camera: the detector's image keypoints lifted with the depth image (numpy, no torch).

Each keypoint (u, v) of the colour image reads the registered depth image (same camera, same size: what the
simulator's RGB-D camera and a RealSense's aligned depth give) at its sub-pixel position, and the camera's
calibration (CameraInfo's K, the optical frame's pose on /tf: `visirl_description.cameras.PinholeCamera`)
turns pixel and depth into a point in the robot's base frame. Nothing else is known: no object labels, no
colours. Depth sampling: bilinear in inverse depth (exact across a flat face) over the four neighbouring pixels
with a reading (0 = no reading is skipped);
a keypoint whose neighbours have no reading at all gets the median depth of its 5 x 5 window, or where that has
none either, of the whole image (a point on its pixel's ray, at the scene's typical depth); NaN only for an image
without any reading.
"""

from __future__ import annotations

import numpy as np

from visirl_description.cameras import PinholeCamera


def sample_depth(depth: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Depth images (N, H, W) m and keypoint pixels (N, K, 2) -> (N, K) m, bilinear (in inverse depth) among
    the neighbours with a reading; else the median of the 5 x 5 window, else of the image; NaN for an image
    without readings."""
    depth = np.asarray(depth, np.float32)
    uv = np.asarray(uv, np.float64)
    n, h, w = depth.shape
    # Pixel (i, j) covers [j, j + 1) x [i, i + 1): its centre is at (j + 0.5, i + 0.5).
    x = np.clip(uv[..., 0] - 0.5, 0.0, w - 1.0)
    y = np.clip(uv[..., 1] - 0.5, 0.0, h - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), w - 2) if w > 1 else np.zeros_like(x, np.int64)
    y0 = np.minimum(np.floor(y).astype(np.int64), h - 2) if h > 1 else np.zeros_like(y, np.int64)
    fx, fy = x - x0, y - y0
    b = np.arange(n)[:, None]
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    corners = np.stack([depth[b, y0, x0], depth[b, y0, x1], depth[b, y1, x0], depth[b, y1, x1]], axis=-1)
    weights = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], axis=-1)
    weights = weights * (corners > 0)
    total = weights.sum(-1)
    # Inverse depth is affine in the pixel coordinates across a plane: interpolating it is exact on flat faces.
    inverse = (weights / np.where(corners > 0, corners, 1.0)).sum(-1)
    out = np.where(total > 1e-9, total / np.maximum(inverse, 1e-12), np.nan)
    for i, k in zip(*np.nonzero(~np.isfinite(out))):
        ci, cj = int(round(y[i, k])), int(round(x[i, k]))
        patch = depth[i, max(ci - 2, 0):ci + 3, max(cj - 2, 0):cj + 3]
        valid = patch[patch > 0]
        if not valid.size:
            valid = depth[i][depth[i] > 0]
        out[i, k] = float(np.median(valid)) if valid.size else np.nan
    return out


def lift_keypoints(keypoints: np.ndarray, depth: np.ndarray, camera: PinholeCamera) -> np.ndarray:
    """Image keypoints (..., K, 3) of (u px, v px, intensity) and their frames' depth images (..., H, W) m ->
    (..., K, 3) points (m) in the camera's base frame; NaN rows only for a depth image without readings."""
    kp = np.asarray(keypoints)
    lead = kp.shape[:-2]
    d = np.asarray(depth).reshape((-1,) + np.asarray(depth).shape[-2:])
    uv = kp[..., :2].reshape(-1, kp.shape[-2], 2)
    z = sample_depth(d, uv)
    return camera.backproject(uv, z).reshape(lead + (kp.shape[-2], 3)).astype(np.float32)
