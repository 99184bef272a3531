"""Dynamics of 3D keypoints with a foreground depth lift (the nearest surface around each keypoint), trained and
benched against the bilinear lift's model. Usage: python foreground_lift.py TOL_M RADIUS_PX OUT (the C3 data, detector
and commands of docs/benchmarks.md#dynamics-3d under runs/rgbd3)."""
import sys
import numpy as np
import visirl_perception.keypoints_3d as k3
import visirl_dynamics.data as dd

TOL = float(sys.argv[1]) if len(sys.argv) > 1 else 0.03
R = int(sys.argv[2]) if len(sys.argv) > 2 else 1
orig = k3.sample_depth


def sample_depth_fg(depth, uv):
    depth = np.asarray(depth, np.float32)
    uv = np.asarray(uv, np.float64)
    n, h, w = depth.shape
    x = np.clip(uv[..., 0] - 0.5, 0.0, w - 1.0)
    y = np.clip(uv[..., 1] - 0.5, 0.0, h - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), w - 2)
    y0 = np.minimum(np.floor(y).astype(np.int64), h - 2)
    fx, fy = x - x0, y - y0
    b = np.arange(n)[:, None]
    x1, y1 = x0 + 1, y0 + 1
    corners = np.stack([depth[b, y0, x0], depth[b, y0, x1], depth[b, y1, x0], depth[b, y1, x1]], axis=-1)
    weights = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], axis=-1)
    # nearest surface in the (2R+2)^2 window around the 4 corners
    big = np.where(depth > 0, depth, np.inf)
    pad = np.pad(big, ((0, 0), (R, R + 1), (R, R + 1)), constant_values=np.inf)
    dmin = np.full(corners.shape[:2], np.inf, np.float32)
    for di in range(0, 2 * R + 2):
        for dj in range(0, 2 * R + 2):
            dmin = np.minimum(dmin, pad[b, y0 + di, x0 + dj])
    ok = (corners > 0) & (corners <= dmin[..., None] + TOL)
    weights = weights * ok
    total = weights.sum(-1)
    inverse = (weights / np.where(corners > 0, corners, 1.0)).sum(-1)
    out = np.where(total > 1e-9, total / np.maximum(inverse, 1e-12), dmin)
    bad = ~np.isfinite(out)
    if bad.any():
        out[bad] = orig(depth, uv)[bad]
    return out


k3.sample_depth = sample_depth_fg
dd.CACHE_FORMAT = f"2-fg{TOL}-{R}"
from visirl_bringup.cli import main  # noqa: E402

out = sys.argv[3]
code = main(["train", "dynamics", "--data", "runs/rgbd3/explore", "runs/rgbd3/demos", "--keypoints",
             "runs/rgbd3/kp/keypoints.safetensors", "--state", "points", "--actions", "cartesian", "--out",
             f"{out}/dynamics.safetensors"])
code = code or main(["bench", "dynamics", "--checkpoint", f"{out}/dynamics.safetensors", "--keypoints",
                     "runs/rgbd3/kp/keypoints.safetensors", "--test-data", "runs/rgbd3/heldout",
                     "--json", f"{out}/dynamics.json"])
sys.exit(code)
