"""The robot's description agrees with the simulator's model of it: the kinematic chain with PyBullet's forward
kinematics of the same URDF, the scene camera with PyBullet's view and projection matrices; commands are
clamped to the joint limits."""

import numpy as np
import pybullet as pb
import pytest
import torch

from visirl_description.cameras import SceneCamera
from visirl_description.kinematics import PandaFK
from visirl_description.panda import ARM_LOWER, ARM_UPPER, COMMAND_LOWER, COMMAND_UPPER, clamp_command, urdf_path


@pytest.fixture(scope="module")
def bullet():
    client = pb.connect(pb.DIRECT)
    robot = pb.loadURDF(str(urdf_path()), useFixedBase=True, physicsClientId=client)
    names = [pb.getJointInfo(robot, i, physicsClientId=client)[12].decode()
             for i in range(pb.getNumJoints(robot, physicsClientId=client))]
    yield client, robot, names.index("panda_grasptarget")
    pb.disconnect(client)


def test_forward_kinematics_matches_pybullet(bullet):
    client, robot, grasp = bullet
    fk = PandaFK()
    rng = np.random.default_rng(0)
    for _ in range(10):
        q = rng.uniform(ARM_LOWER, ARM_UPPER)
        for i, v in enumerate(q):
            pb.resetJointState(robot, i, float(v), physicsClientId=client)
        state = pb.getLinkState(robot, grasp, computeForwardKinematics=True, physicsClientId=client)
        p, axis = fk(torch.tensor(q, dtype=torch.float64))
        np.testing.assert_allclose(p.numpy(), state[4], atol=1e-6)
        z = np.asarray(pb.getMatrixFromQuaternion(state[5])).reshape(3, 3)[:, 2]
        np.testing.assert_allclose(axis.numpy(), z, atol=1e-6)
    q = torch.zeros(2, 5, 9, requires_grad=True)  # batched, differentiable in the arm joints only
    p, _ = fk(q)
    assert p.shape == (2, 5, 3)
    (g,) = torch.autograd.grad(p[..., 0].sum(), q)
    assert torch.isfinite(g).all() and g[..., :7].abs().sum() > 0 and g[..., 7:].abs().sum() == 0


def test_the_scene_camera_is_pybullets_pinhole():
    cam = SceneCamera(eye=(1.1, 0.3, 0.9), target=(0.5, 0.0, 0.05), fov_deg=45.0, near=0.05, far=4.0)
    view = np.asarray(pb.computeViewMatrix(cam.eye, cam.target, [0, 0, 1])).reshape(4, 4).T  # column-major
    proj = np.asarray(pb.computeProjectionMatrixFOV(cam.fov_deg, 1.0, cam.near, cam.far)).reshape(4, 4).T
    np.testing.assert_allclose(cam.view_matrix(), view, atol=1e-6)
    np.testing.assert_allclose(cam.projection_matrix(), proj, atol=1e-6)
    size = 64
    np.testing.assert_allclose(cam.project(np.array([cam.target]), size), [[size / 2, size / 2]], atol=1e-9)
    # The intrinsics project a camera-frame point where project() puts it (v down, the camera looks down -z).
    p = np.array([0.6, 0.1, 0.1])
    x, y, z = (cam.view_matrix() @ np.r_[p, 1.0])[:3]
    u, v, w = cam.intrinsics(size) @ np.array([x, -y, -z])
    np.testing.assert_allclose(cam.project(p[None], size)[0], [u / w, v / w], atol=1e-9)


def test_the_pinhole_back_projects_what_the_scene_camera_projects():
    cam = SceneCamera(eye=(1.1, 0.3, 0.9), target=(0.5, 0.0, 0.05), fov_deg=45.0, near=0.05, far=4.0)
    pin = cam.pinhole(96)
    rng = np.random.default_rng(0)
    pts = rng.uniform([0.2, -0.4, 0.0], [0.8, 0.4, 0.5], (50, 3))
    uv, z = pin.project(pts)
    np.testing.assert_allclose(uv, cam.project(pts, 96), atol=1e-9)
    eye = np.asarray(cam.eye)
    forward = (np.asarray(cam.target) - eye) / np.linalg.norm(np.asarray(cam.target) - eye)
    np.testing.assert_allclose(z, (pts - eye) @ forward, atol=1e-9)  # depth along the optical axis
    np.testing.assert_allclose(pin.backproject(uv, z), pts, atol=1e-9)
    np.testing.assert_allclose(pin.base_from_optical[:3, 3], eye, atol=1e-12)
    with pytest.raises(ValueError, match="finite"):
        type(pin)(np.full((3, 3), np.nan), np.eye(4))


def test_commands_are_clamped_to_the_joint_limits():
    inside = (COMMAND_LOWER + COMMAND_UPPER) / 2
    assert clamp_command(inside)[1] is False and np.array_equal(clamp_command(inside)[0], inside)
    out, clamped = clamp_command(COMMAND_UPPER + 1.0)
    assert clamped and np.array_equal(out, COMMAND_UPPER)
    assert np.array_equal(clamp_command(COMMAND_LOWER - 1.0)[0], COMMAND_LOWER)
