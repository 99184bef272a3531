"""3D keypoints from RGB-D: depth sampling and lifting against known geometry."""

import numpy as np

from visirl_description.cameras import SceneCamera
from visirl_perception.keypoints_3d import lift_keypoints, sample_depth


def test_depth_is_sampled_bilinearly_between_pixel_centres_and_skips_missing_readings():
    depth = np.array([[[1.0, 2.0], [3.0, 4.0]]], np.float32)
    uv = np.array([[[0.5, 0.5], [1.5, 0.5], [1.0, 1.0], [0.0, 0.0], [1.25, 0.5]]])
    # bilinear in inverse depth: 1 / mean(1/d) of the corners between centres
    np.testing.assert_allclose(sample_depth(depth, uv), [[1.0, 2.0, 4 / (1 + 1 / 2 + 1 / 3 + 1 / 4), 1.0,
                                                          1 / (0.25 + 0.75 / 2)]], rtol=1e-6)
    holes = depth.copy()
    holes[0, 0, 1] = 0.0  # no reading: the other neighbours share its weight
    np.testing.assert_allclose(sample_depth(holes, np.array([[[1.0, 0.5]]])), [[1.0]], atol=1e-6)
    empty = np.zeros((1, 8, 8), np.float32)
    empty[0, 6, 6] = 2.0  # within the 5 x 5 window of (4, 4), outside its four neighbours
    empty[0, 7, 7] = 3.0  # outside both windows below: the image's median is the last resort
    np.testing.assert_allclose(sample_depth(empty, np.array([[[4.0, 4.0], [1.0, 1.0]]])), [[2.0, 2.5]])
    assert np.isnan(sample_depth(np.zeros((1, 4, 4), np.float32), np.array([[[2.0, 2.0]]]))).all()


def test_keypoints_on_a_rendered_plane_lift_to_the_plane():
    """A depth image of the plane z = 0.02 computed from the calibration; lifted keypoints lie on it where the
    image rays meet it."""
    size = 32
    cam = SceneCamera(eye=(1.2, 0.9, 1.0), target=(0.4, 0.0, 0.2), fov_deg=44.0).pinhole(size)
    j, i = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5)
    k_inv = np.linalg.inv(cam.k)
    rays = np.stack([j, i, np.ones_like(j)], -1) @ k_inv.T  # optical-frame rays at depth 1
    r, t = cam.base_from_optical[:3, :3], cam.base_from_optical[:3, 3]
    depth = ((0.02 - t[2]) / (rays @ r.T)[..., 2]).astype(np.float32)  # depth along the optical axis
    kp = np.array([[[5.3, 7.9, 1.0], [20.0, 16.5, 0.4], [12.25, 28.0, 0.9]]])
    pts = lift_keypoints(kp, depth[None], cam)
    assert pts.shape == (1, 3, 3)
    np.testing.assert_allclose(pts[0, :, 2], 0.02, atol=1e-5)  # inverse depth is affine across a plane
    uv, _ = cam.project(pts[0])
    np.testing.assert_allclose(uv, kp[0, :, :2], atol=1e-3)
