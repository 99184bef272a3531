"""The wrist camera's view of the cube: its yaw and position, on drawn squares and on rendered frames."""

import math

import numpy as np
import pytest

from visirl_description.cameras import WristCamera, world_yaw, wrap_quarter
from visirl_perception.wrist_cube import YawConfig, centroid, image_angle


def _square(angle_deg: float, size: int = 64, half: float = 9.0, centre=(30.0, 34.0)) -> np.ndarray:
    """A red square rotated by angle_deg (image coordinates) on grey."""
    img = np.full((size, size, 3), 140, dtype=np.uint8)
    v, u = np.mgrid[0:size, 0:size] + 0.5
    a = math.radians(angle_deg)
    x = (u - centre[0]) * math.cos(a) + (v - centre[1]) * math.sin(a)
    y = -(u - centre[0]) * math.sin(a) + (v - centre[1]) * math.cos(a)
    img[(np.abs(x) <= half) & (np.abs(y) <= half)] = (230, 38, 25)
    return img


@pytest.mark.parametrize("angle", [0.0, 12.0, 31.0, 44.0, 60.0, 85.0])
def test_the_rectangle_angle_of_a_drawn_square(angle):
    got, n = image_angle(_square(angle))
    assert n > 250
    assert abs(float(wrap_quarter(math.radians(angle) - got))) < math.radians(3.0)
    uv, _ = centroid(_square(angle))
    np.testing.assert_allclose(uv, [30.0, 34.0], atol=0.3)


def test_the_rectangle_search_on_each_rows_outer_corners_equals_the_search_on_every_pixel():
    def every_pixel(img, cfg=YawConfig()):  # the search as first written: all four corners of every pixel
        from visirl_perception.wrist_cube import cube_mask

        v, u = np.nonzero(cube_mask(img, cfg))
        corners = np.concatenate([np.stack([u + a, v + b], 1) for a in (0, 1) for b in (0, 1)]).astype(np.float64)
        corners -= corners.mean(0)
        th = np.radians(np.arange(0.0, 90.0, cfg.step_deg))
        x = corners[:, :1] * np.cos(th) + corners[:, 1:] * np.sin(th)
        y = corners[:, 1:] * np.cos(th) - corners[:, :1] * np.sin(th)
        return float(th[int(np.argmin((x.max(0) - x.min(0)) * (y.max(0) - y.min(0))))])

    rng = np.random.default_rng(0)
    for _ in range(40):
        img = _square(rng.uniform(0, 90), half=rng.uniform(6, 14), centre=tuple(rng.uniform(26, 38, 2)))
        img[rng.uniform(size=img.shape[:2]) < 0.05] = 140  # holes: rows with gaps, non-convex masks
        got, n = image_angle(img)
        assert got is not None and got == every_pixel(img), n


def test_no_estimate_when_the_cube_is_small_cut_by_the_border_or_absent():
    assert image_angle(_square(10, half=2.0))[0] is None  # too few pixels
    assert image_angle(_square(10, centre=(3.0, 30.0)))[0] is None  # touches the border
    assert image_angle(np.zeros((64, 64, 3), dtype=np.uint8)) == (None, 0)
    with pytest.raises(ValueError, match="H, W, 3"):
        image_angle(np.zeros((64, 64)))
    with pytest.raises(ValueError, match="YawConfig"):
        YawConfig(min_pixels=0)


def test_world_yaw_wraps_into_a_quarter_turn():
    assert world_yaw(0.1, 0.3) == pytest.approx(0.2)
    assert world_yaw(0.0, math.pi / 2 + 0.1) == pytest.approx(0.1)
    assert -math.pi / 4 <= world_yaw(1.4, -1.2) < math.pi / 4


def test_rendered_wrist_frames_give_the_cube_yaw_and_position():
    """Frames from the simulator's wrist camera, the hand above the cube at several heights and turns; the
    simulator's poses only score them."""
    import pybullet as pb

    from visirl_sim.config import SimConfig
    from visirl_sim.expert import ScriptedExpert
    from visirl_sim.panda_env import PandaPickPlaceEnv

    from visirl_sim.robot import GRASP_LINK

    cam = WristCamera()
    cfg = SimConfig(image_size=32, wrist_camera=True)
    rng = np.random.default_rng(0)
    yaw_err, xy_err = [], []
    with PandaPickPlaceEnv(cfg) as env:
        for seed in range(4):
            obs = env.reset(seed)
            pv = env.privileged()
            expert = ScriptedExpert(cfg)
            expert.reset(obs.joint_position, pv.small_cube_pose, pv.big_cube_pose, seed)
            for _ in range(30):
                obs, _ = env.step(expert.act(obs.joint_position), render=False)
            for turn in rng.uniform(-0.6, 0.6, 2):
                q = obs.joint_position.copy()
                q[6] += turn
                env.client.resetJointState(env.robot, 6, q[6])
                img = env.observe().wrist_rgb
                assert img.shape == (64, 64, 3)
                angle, _n = image_angle(img)
                uv, _n = centroid(img)
                assert angle is not None and uv is not None
                link = env.client.getLinkState(env.robot, GRASP_LINK, computeForwardKinematics=True)
                frame = np.eye(4)  # the grasp frame's pose, as the robot's forward kinematics gives it
                frame[:3, :3] = np.asarray(pb.getMatrixFromQuaternion(link[5])).reshape(3, 3)
                frame[:3, 3] = link[4]
                x, y, z, w = pv.small_cube_pose[3:]
                true_yaw = math.atan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z))
                yaw_err.append(abs(float(wrap_quarter(world_yaw(angle, math.atan2(frame[1, 0], frame[0, 0]))
                                                      - true_yaw))))
                xy_err.append(np.linalg.norm(cam.ground_point(frame, uv, 64, cam.cube_plane) - pv.small_cube_pose[:2]))
    assert np.median(yaw_err) < math.radians(5) and max(yaw_err) < math.radians(12)
    assert np.median(xy_err) < 0.01 and max(xy_err) < 0.02
