"""The keypoint-frame cost: roles of the keypoints without labels, goals in the frame of the seen cube, gates on
what is seen, and no forward kinematics anywhere (a planted cost that reads it is told apart)."""

import numpy as np
import pytest
import torch

from visirl_planner.costs import Cost, Trajectory, keypoint_space
from visirl_planner.keypoint_frame import keypoint_roles
from visirl_planner.registry import COSTS, make_cost

K, T, TG, TR = 5, 12, 4, 8  # keypoints, demo steps, grasp step, release step


def _demos(n=6, seed=0):
    """Synthetic demos (n, T, K, 3) / (n, T, 9): keypoint 0 background (still), 1 the cube (still until the grasp,
    then carried), 2 and 3 the hand (2 meets the cube at the grasp, 3 a little off with scatter), 4 the elbow
    (moves little but more than the background). Fingers close at TG and open at TR."""
    g = torch.Generator().manual_seed(seed)
    z = torch.zeros(n, T, K, 3)
    z[..., 2] = 1.0
    q = torch.zeros(n, T, 9)
    q[:, :, 7:9] = 0.04
    q[:, TG:TR, 7:9] = 0.02
    for i in range(n):
        cube = 30 + 30 * torch.rand(2, generator=g)
        start = torch.tensor([10.0, 10.0])
        place = torch.tensor([60.0, 20.0])
        z[i, :, 0, :2] = torch.tensor([80.0, 80.0])
        for t in range(T):
            hand = start + (cube - start) * min(t / TG, 1.0) if t <= TG else \
                cube + (place - cube) * min((t - TG) / (TR - TG), 1.0)
            z[i, t, 2, :2] = hand
            z[i, t, 3, :2] = hand + torch.tensor([3.0, -2.0]) + 0.5 * (t / T) * torch.randn(2, generator=g)
            z[i, t, 1, :2] = cube if t <= TG else hand
            z[i, t, 4, :2] = torch.tensor([5.0, 40.0]) + 0.2 * hand
    return z, q


def test_roles_come_from_the_demos_motion_alone():
    z, q = _demos()
    roles = keypoint_roles(z, q)
    assert roles["cube"] == 1
    assert roles["static"] == [0]
    assert roles["hand"][0] == 2 and set(roles["hand"]) == {2, 3, 4}  # 2 meets the cube the same way every time
    # the hand drags the cube keypoint before the grasp (as a detector's did on one pipeline chain): the cube is
    # still the keypoint whose start varies between demos
    dragged = z.clone()
    for t in range(1, TG):
        dragged[:, t, 1, :2] += 3.0 * t
    assert keypoint_roles(dragged, q)["cube"] == 1
    # all cubes at one spot: the motion rule
    one_spot = z.clone()
    one_spot[:, :TG + 1, 1, :2] = z[:1, :TG + 1, 1, :2]
    assert keypoint_roles(one_spot, q)["cube"] == 1


def _cost():
    z, q = _demos()
    cost = make_cost("keypoint_frame", num_keypoints=K, centres=3)
    cost.prepare(z, q, 96)
    return cost, z, q


def test_the_goal_moves_with_the_seen_cube_and_keeps_the_hand_to_cube_relation():
    cost, z, q = _cost()
    d = 2
    for shift in (torch.tensor([0.0, 0.0]), torch.tensor([4.0, -3.0]), torch.tensor([-6.0, 5.0])):
        z0 = z[d, 0].clone()
        z0[1, :2] += shift  # the cube seen elsewhere, nothing else moved
        goal = cost.episode_goal(z[d:d + 1], q[d:d + 1], z0)
        grasp_row = TG - 1  # row r is demo step r + 1
        rel = goal.z[grasp_row, 2, :2] - goal.z[grasp_row, 1, :2]
        torch.testing.assert_close(rel, z[d, TG, 2, :2] - z[d, TG, 1, :2])  # the hand meets the cube as in the demo
        torch.testing.assert_close(goal.z[grasp_row, 1, :2], z0[1, :2])  # where the cube is seen now
        torch.testing.assert_close(goal.z[-1, 2, :2], z[d, -1, 2, :2])  # placed where the demos' target stood
        torch.testing.assert_close(goal.z[:, 0, :2], z0[0, :2].expand(T - 1, 2))  # background: no cost
    # the whole scene elsewhere in the image (a shifted camera): until the grasp, the goal shifts with it
    s = torch.tensor([7.0, -4.0])
    moved = z.clone()
    moved[..., :2] += s
    a = cost.episode_goal(z, q, z[d, 0])
    b = cost.episode_goal(moved, q, moved[d, 0])
    torch.testing.assert_close(b.z[: TG, :, :2], a.z[: TG, :, :2] + s)


def _posture(cube: torch.Tensor) -> torch.Tensor:
    """(7,) a made-up grasp posture, quadratic in the cube keypoint's image position."""
    x, y = (cube[0] - 45) / 10, (cube[1] - 45) / 10
    return torch.stack([0.1 * x, -0.05 * y, 0.02 * x * y, -2.0 + 0.03 * x * x, 0.01 * y, 1.5 + 0.04 * y * y,
                        0.2 * x - 0.1 * y])


def test_the_arm_goal_follows_the_grasp_posture_the_demos_used_for_the_seen_cube():
    """The posture goal: the demos' grasp joints learned against their cube keypoint (a quadratic map, no
    kinematics); the goal's arm joints move by the map's change until the grasp and not after the release."""
    z, q = _demos(n=16)
    for i in range(16):  # arms that reach the cube: a posture per cube position, held from the grasp on
        grasp = _posture(z[i, 0, 1, :2])
        q[i, :, :7] = grasp * torch.clamp(torch.arange(T, dtype=torch.float32) / TG, max=1.0)[:, None]
        q[i, TR:, :7] = grasp + 0.3
    cost = make_cost("keypoint_frame", num_keypoints=K, centres=3)
    cost.prepare(z, q, 96)
    for cube in (torch.tensor([33.0, 52.0]), torch.tensor([50.0, 40.0])):  # within the demos' spread
        torch.testing.assert_close(cost.grasp_posture(cube), _posture(cube), atol=1e-3, rtol=0)
    d = 3
    z0 = z[d, 0].clone()
    z0[1, :2] = torch.tensor([50.0, 40.0])
    goal = cost.episode_goal(z[d:d + 1], q[d:d + 1], z0)
    torch.testing.assert_close(goal.q[TG - 1, :7], _posture(z0[1, :2]), atol=1e-3, rtol=0)  # row TG-1 = step TG
    torch.testing.assert_close(goal.q[TR:, :7], q[d, TR + 1:, :7])  # after the release: the demo's own
    torch.testing.assert_close(goal.q[:, 7:], q[d, 1:, 7:])  # fingers untouched
    same = cost.episode_goal(z[d:d + 1], q[d:d + 1], z[d, 0])  # the demo's own cube: (almost) its own joints
    torch.testing.assert_close(same.q, q[d, 1:], atol=1e-3, rtol=0)


def test_gates_wait_on_the_seen_hand_and_at_the_release_on_the_cube():
    cost, z, q = _cost()
    goal = cost.episode_goal(z[:1], q[:1], z[0, 0])
    grasp, release = goal.gates
    assert (grasp, release) == (TG - 2, TR - 2)
    seen = goal.z[grasp].clone()
    assert cost.hold(goal, grasp, q[0, 0].numpy(), 0.01, z=seen.numpy()) is None
    away = seen.clone()
    away[cost.hand_k, :2] += 3.0
    assert cost.hold(goal, grasp, q[0, 0].numpy(), 0.01, z=away.numpy()) == grasp
    assert cost.hold(goal, grasp + 1, q[0, 0].numpy(), 0.01, z=away.numpy()) is None  # not a gate
    at_release = goal.z[release].clone()
    at_release[1, :2] += 3.0  # the hand is there, the carried cube is not where the demo's was
    assert cost.hold(goal, release, q[0, 0].numpy(), 0.01, z=at_release.numpy()) == release
    assert cost.hold(goal, grasp, q[0, 0].numpy(), 0.01) is None  # nothing seen: no gate


def test_the_cost_reads_keypoints_and_joints_and_is_differentiable():
    cost, z, q = _cost()
    goal = cost.episode_goal(z[:1], q[:1], z[0, 0])
    g = torch.Generator().manual_seed(1)
    traj = Trajectory(goal.z[None, :5] + torch.randn(1, 5, K, 3, generator=g),
                      q[:1, :5] + 0.01 * torch.randn(1, 5, 9, generator=g),
                      0.01 * torch.randn(1, 4, 8, generator=g), 96)
    c = cost(traj, goal)
    (grad,) = torch.autograd.grad(c, [cost.log_w])
    assert torch.isfinite(grad).all() and (grad.abs().sum(0) > 0).all()  # every keypoint, opening and posture term
    hand, bent = traj.z.clone(), traj.q.clone()
    hand[:, :, 2, :2] += 2.0
    bent[:, 1:, 0] += 0.3
    with torch.no_grad():
        assert float(cost(Trajectory(hand, traj.q, traj.du, 96), goal)) > float(c)
        assert float(cost(Trajectory(traj.z, bent, traj.du, 96), goal)) > float(c)


@pytest.mark.parametrize("name", ["keypoint_frame", "keypoint_frame_weighted", "keypoint_frame_time_dependent"])
def test_the_closed_form_gradient_equals_autograd(name):
    z, q = _demos()
    cost = make_cost(name, num_keypoints=K, centres=3)
    cost.prepare(z, q, 96)
    with torch.no_grad():
        cost.log_w.add_(0.5 * torch.randn(cost.log_w.shape, generator=torch.Generator().manual_seed(3)))
    goal = cost.episode_goal(z[:1], q[:1], z[0, 0]).from_step(2)
    g = torch.Generator().manual_seed(1)
    traj = Trajectory(goal.z[None, :5] + torch.randn(2, 5, K, 3, generator=g),
                      q[:1, :5] + 0.01 * torch.randn(2, 5, 9, generator=g),
                      0.01 * torch.randn(2, 4, 8, generator=g), 96)
    ref = Cost.trajectory_grad(cost, traj, goal)  # the base class: autograd on leaf copies
    for a, b in zip(cost.trajectory_grad(traj, goal), ref):
        torch.testing.assert_close(a, torch.zeros_like(a) if b is None else b, rtol=1e-5, atol=1e-6)


def test_the_planners_reverse_pass_through_commanded_joints_equals_autograd():
    from visirl_dynamics.config import DynamicsConfig
    from visirl_dynamics.model import DynamicsModel
    from visirl_planner.config import MpcConfig
    from visirl_planner.mpc import CommandedJoints, GradientMPC, PlanState

    torch.manual_seed(0)
    dyn = DynamicsModel(DynamicsConfig(num_keypoints=K, image_size=96, hidden=16))
    cost, z, q = _cost()
    goal = cost.episode_goal(z[:1], q[:1], z[0, 0])
    home = torch.tensor([[0.0, 1.6, 0.0, -2.2, 0.0, 1.9, 0.785, 0.03, 0.03]])  # joint 2 near its upper limit
    state = PlanState(z[:1, 0], home, home)
    du = 0.05 * torch.randn(1, 4, 8)
    du[:, :, 1] = 0.1  # joint 2 runs into its limit: the clamp passes no gradient there
    mpc = GradientMPC(CommandedJoints(dyn), MpcConfig(horizon=4))
    fast = mpc.gradient(state, cost, goal, du, create_graph=False)
    slow = mpc.gradient(state, cost, goal, du, create_graph=True)  # autograd through the whole rollout
    torch.testing.assert_close(fast, slow, rtol=1e-4, atol=1e-5)
    zz, qq, cache = mpc.dynamics.rollout_cached(state.z, state.q, state.q_prev, du)
    only_joints = mpc.dynamics.rollout_vjp(cache, torch.zeros_like(zz), torch.ones_like(qq))
    assert float(only_joints[0, -1, 1]) == 0.0 and float(only_joints[0, 0, 0]) == 4.0  # clamped; 4 later steps


def _run_everything(name, z, q):
    cost = make_cost(name, num_keypoints=K, centres=3)
    cost.prepare(z, q, 96)
    goal = cost.episode_goal(z, q, z[0, 0])
    steps = 4
    traj = Trajectory(z[:1, : steps + 1].clone(), q[:1, : steps + 1].clone(), torch.zeros(1, steps, 8), 96)
    cost(traj, goal.from_step(0))
    for gate in goal.gates:
        cost.hold(goal, gate, q[0, 0].numpy(), 0.01, z=z[0, 0].numpy())
    cost.failed(goal, 5, q[0, 0].numpy())
    cost.home_goal(goal, q[0, 0].numpy())
    return cost


def test_keypoint_frame_declares_and_keeps_to_keypoints_without_kinematics(no_kinematics):
    z, q = _demos()
    cost = _run_everything("keypoint_frame", z, q)
    assert keypoint_space(cost) and cost.uses_keypoints


def test_a_cost_that_reads_forward_kinematics_is_not_a_keypoint_space_cost(no_kinematics):
    """The planted case: task_frame scores joints through forward kinematics; with the kinematics disabled it
    fails, and its declaration says so."""
    z, q = _demos()
    with pytest.raises(AssertionError, match="forward kinematics used"):
        _run_everything("task_frame", z, q)
    assert not keypoint_space(COSTS["task_frame"])
    assert {n for n, c in COSTS.items() if keypoint_space(c)} >= {"keypoint_frame", "weighted", "rbf"}


def test_a_failed_grasp_sends_the_hand_back_to_the_seen_start():
    cost, z, q = _cost()
    goal = cost.episode_goal(z[:1], q[:1], z[0, 0])
    shut = q[0, TG].numpy().copy()
    shut[7:9] = 0.0
    assert cost.failed(goal, goal.gates[0] + 3, shut)
    assert not cost.failed(goal, goal.gates[0] + 3, q[0, TG].numpy())  # holding something
    start = q[0, 0].numpy().copy()
    start[:7] = [0.1, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8]
    home = cost.home_goal(goal, start)
    assert home.gates == (0,) and home.steps == 1
    torch.testing.assert_close(home.z[0], z[0, 0])
    torch.testing.assert_close(home.q[0], torch.as_tensor(start, dtype=torch.float32))  # the posture too
    assert np.isclose(float(home.grip[0, 3]), 0.08)


def test_the_wrist_image_turns_the_last_joint_square_to_the_cube_and_the_grasp_waits_for_it():
    """`turn`: joint 7's goal is the joints seen now plus the cube's angle in the wrist image (of the square's
    equivalent angles, the nearest the last turn), until the grasp, blending back by the release; the grasp gate
    waits for it; goals without an aim (IRL's) are untouched."""
    cost, z, q = _cost()
    goal = cost.episode_goal(z[:1], q[:1], z[0, 0])
    grasp, release = goal.gates
    now = q[0, 0].numpy().copy()
    now[6] = 0.5
    turned = cost.turn(goal, 1, now, np.radians(30))
    target = 0.5 + np.radians(30)
    assert np.isclose(turned.aim["turn"], target)
    torch.testing.assert_close(turned.q[: grasp + 1, 6], torch.full((grasp + 1,), target), atol=1e-6, rtol=0)
    torch.testing.assert_close(turned.q[release + 1:, 6], goal.q[release + 1:, 6])  # after the release: the demo's
    torch.testing.assert_close(turned.q[:, :6], goal.q[:, :6])  # nothing else turns
    # seen at 89 deg after turning 1 deg too far: -1 deg of the same square, not a turn of 89 deg more
    now[6] = target + np.radians(1)
    again = cost.turn(turned, 2, now, np.radians(89))
    assert np.isclose(again.aim["turn"], target, atol=1e-6)
    # the grasp gate: the hand keypoints are there, joint 7 is not yet
    seen = goal.z[grasp].numpy()
    assert cost.hold(again, grasp, now, 0.01, z=seen) is None  # 1 deg off: within YAW_TOLERANCE
    now[6] = target - 0.3
    assert cost.hold(again, grasp, now, 0.01, z=seen) == grasp
    assert cost.hold(goal, grasp, now, 0.01, z=seen) is None  # never turned: the keypoints alone
    assert cost.turn(again, grasp + 1, now, 0.2) is again  # past the grasp: no more turning
    irl_goal = cost.demo_goal(z, q)
    assert cost.turn(irl_goal, 0, now, 0.2) is irl_goal


def test_the_controller_turns_the_goal_from_the_wrist_image_only_with_wrist_yaw():
    """MpcConfig.wrist_yaw: the controller reads the cube's angle in the wrist image and turns the goal (before
    the grasp); without it, or without a whole cube in view, the goal is the episode's."""
    from visirl_planner.config import MpcConfig
    from visirl_planner.mpc import MpcController
    from visirl_testing.linear_dynamics import LinearDynamics

    def _square(deg):  # the red cube seen from above, turned by deg in the image, on grey
        img = np.full((64, 64, 3), 140, dtype=np.uint8)
        v, u = np.mgrid[0:64, 0:64] - 31.5
        c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
        img[(np.abs(u * c + v * s) <= 9) & (np.abs(v * c - u * s) <= 9)] = (230, 38, 25)
        return img

    cost, z, q = _cost()
    q0 = q[0, 0].numpy()
    for wrist_yaw, image, turned in ((True, _square(20), True), (False, _square(20), False),
                                     (True, np.zeros((64, 64, 3), np.uint8), False)):
        goal = cost.episode_goal(z[:1], q[:1], z[0, 0])
        cfg = MpcConfig(horizon=3, iterations=1, joint_rollout="commanded", wrist_yaw=wrist_yaw)
        assert cfg.uses_wrist == wrist_yaw  # the simulator renders a wrist camera for it
        ctrl = MpcController(LinearDynamics(K), cost, cfg, goal)
        ctrl.act(z[0, 0].numpy(), q0, wrist=image)
        assert ("turn" in (ctrl.goal.aim or {})) == turned
        if turned:
            assert abs(ctrl.goal.aim["turn"] - (q0[6] + np.radians(20))) < np.radians(2)
