"""The task-frame cost: forward kinematics, demo landmarks, the cube locator, goals, planning with commanded joints."""

import numpy as np
import pytest
import torch

from visirl_planner.config import MpcConfig
from visirl_planner.costs import Goal
from visirl_planner.registry import make_cost
from visirl_planner.mpc import CommandedJoints, GradientMPC, PlanState, joint_rollout
from visirl_planner.task_frame import fit_locator, landmarks
from visirl_testing.linear_dynamics import LinearDynamics


def test_landmarks_from_the_finger_opening():
    o = np.array([0.08] * 9 + [0.066, 0.055, 0.05, 0.05, 0.05, 0.05, 0.05, 0.065, 0.08, 0.08])
    q = np.zeros((len(o), 9))
    q[:, 7] = q[:, 8] = o / 2
    assert landmarks(q) == (9, 16)
    assert landmarks(np.zeros((5, 9))) == (4, 4)  # no grasp: both fall back to the last step


def test_locator_finds_the_cube_keypoint_and_its_map():
    g = torch.Generator().manual_seed(0)
    d, k, size = 20, 6, 96
    z0 = torch.rand(d, k, 3, generator=g) * size
    uv = z0[:, 4, :2] / size
    xy = torch.stack([0.3 + 0.4 * uv[:, 1] + 0.05 * uv[:, 0] ** 2, -0.3 + 0.6 * uv[:, 0] - 0.02 * uv[:, 0] * uv[:, 1]], 1)
    best, w, loo = fit_locator(z0, xy, size, ridge=1e-9)
    assert best == 4 and float(loo[4]) < 1e-4 and float(loo.max()) > 1e-2
    with pytest.raises(ValueError, match="at least 3"):
        fit_locator(z0[:2], xy[:2], size)


def _panda_demos(n=6, steps=12, seed=0):
    """Joint paths from home that close the fingers at step 5 and open them at step 9."""
    rng = np.random.default_rng(seed)
    home = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785, 0.04, 0.04])
    qs = []
    for _ in range(n):
        rate = np.concatenate([rng.normal(0, 0.05, 7), [0, 0]])
        q = home + np.arange(steps)[:, None] * rate
        q[5:9, 7:] = 0.025
        qs.append(q)
    return torch.tensor(np.stack(qs), dtype=torch.float32)


def test_episode_goal_moves_the_demo_path_onto_the_located_cube():
    q = _panda_demos()
    k, size = 4, 96
    cost = make_cost("task_frame", num_keypoints=k, centres=3, image_size=size)
    grasp = cost.grasp_points(q)[:, :2]
    z = torch.rand(len(q), q.shape[1], k, 3, generator=torch.Generator().manual_seed(1)) * size
    z[:, 0, 2, 0] = grasp[:, 0] * 200  # keypoint 2's first position is where that demo's cube (grasp) was
    z[:, 0, 2, 1] = grasp[:, 1] * 200 + 40
    cost.prepare(z, q, size)
    assert int(cost.locator_k) == 2
    z_now = z[3, 0].clone()
    z_now[2, 0] += 0.02 * 200  # the cube 2 cm further along x than in demo 3
    goal = cost.episode_goal(z, q, z_now)
    torch.testing.assert_close(cost.locate(z_now), grasp[3] + torch.tensor([0.02, 0.0]), atol=5e-3, rtol=0)
    own = cost.grip_targets(q[3], torch.zeros(2))
    shift = goal.grip - own[1:]
    tg, tr = landmarks(q[3].numpy())
    assert torch.allclose(shift[: tg, 0], torch.tensor(0.02), atol=5e-3)  # until the grasp: cube frame
    assert torch.allclose(shift[tr:], torch.zeros(()), atol=1e-6)  # from the release: the demo's own path
    assert goal.total == q.shape[1] - 1
    later = goal.from_step(2)
    assert later.grip.shape[0] == goal.grip.shape[0] - 3 and later.t0 == 2


def test_planning_with_commanded_joints_reaches_a_grasp_target():
    k = 3
    dyn = LinearDynamics(k)
    cost = make_cost("task_frame", num_keypoints=k, centres=3)
    assert isinstance(joint_rollout(dyn, cost), CommandedJoints) and joint_rollout(dyn, cost, "model") is dyn
    home = torch.tensor([[0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785, 0.04, 0.04]])
    start, _ = cost.fk(home)
    target = start + torch.tensor([[0.08, -0.05, -0.1]])
    steps = 6
    grip = torch.cat([target, torch.full((1, 1), 0.08)], -1).expand(steps, 4)
    goal = Goal(torch.zeros(steps, k, 3), grip=grip)
    mpc = GradientMPC(joint_rollout(dyn, cost), MpcConfig(horizon=steps, iterations=60, lr=0.02))
    plan = mpc.plan(PlanState(torch.zeros(1, k, 3), home, home), cost, goal)
    end, axis = cost.fk(plan.trajectory.q[0, -1])
    assert float((end - target[0]).norm()) < 0.01  # within 1 cm of a target 14 cm away
    assert float(axis[2]) < -0.95  # still pointing down
    z, q = CommandedJoints(dyn).rollout(torch.zeros(1, k, 3), home, home, plan.du)
    torch.testing.assert_close(q[:, -1, :7], home[:, :7] + plan.du[:, :, :7].sum(1))


def test_commanded_joints_stop_at_the_joint_limits_and_may_skip_the_model():
    from visirl_description.panda import COMMAND_UPPER

    k = 3
    dyn = LinearDynamics(k)
    home = torch.tensor([[0.0, 1.6, 0.0, -2.2, 0.0, 1.9, 0.785, 0.03, 0.03]], dtype=torch.float64)
    du = torch.zeros(1, 4, 8, dtype=torch.float64)
    du[:, :, 1] = 0.1  # joint 2 runs into its upper limit (1.8326 rad) in the fourth step
    du[:, :, 7] = 0.01  # the fingers into theirs (0.04 m each)
    du.requires_grad_(True)
    z, q = CommandedJoints(dyn).rollout(torch.zeros(1, k, 3, dtype=torch.float64), home, home, du)
    torch.testing.assert_close(q[0, :, 1], torch.tensor([1.6, 1.7, 1.8, COMMAND_UPPER[1], COMMAND_UPPER[1]], dtype=torch.float64))
    assert q[0, -1, 7:].detach().tolist() == pytest.approx([0.04, 0.04])
    (g,) = torch.autograd.grad(q[0, -1, 1], du)
    assert float(g[0, 0, 1]) == 0.0  # at the limit the commands pass no gradient: the plan moves other joints
    moving = CommandedJoints(dyn).rollout(torch.zeros(1, k, 3, dtype=torch.float64), home, home, du.detach())[0]
    assert float((moving[:, -1] - moving[:, 0]).abs().sum()) > 0  # the model moves the keypoints
    still, _ = CommandedJoints(dyn, keypoints=False).rollout(torch.ones(1, k, 3, dtype=torch.float64), home, home, du)
    assert still.shape == (1, 5, k, 3) and float((still - 1).abs().max()) == 0.0  # the model is not run
    cost = make_cost("task_frame", num_keypoints=k, centres=3)
    assert not joint_rollout(dyn, cost, keypoints=False).keypoints  # task_frame scores joints only
    assert joint_rollout(dyn, cost).keypoints  # IRL's loss is on the keypoints


def test_finger_targets_are_the_demonstrators_commands_and_gates_sit_before_grasp_and_release():
    q = _panda_demos(n=1)[0]
    cost = make_cost("task_frame", num_keypoints=3, centres=3)
    u = torch.cat([q[:, :7], q[:, 7:8]], 1).clone()
    u[4:8, 7] = 0.0  # commanded shut one step before the measured fingers stop on the cube (at 2.5 cm each)
    own = cost.grip_targets(q, torch.zeros(2))
    cmd = cost.grip_targets(q, torch.zeros(2), u)
    torch.testing.assert_close(own[:, 3], q[:, 7] + q[:, 8])
    torch.testing.assert_close(cmd[1:, 3], 2 * u[:-1, 7])
    assert float(cmd[5:9, 3].abs().max()) == 0.0 and float(own[5:9, 3].min()) == pytest.approx(0.05)
    torch.testing.assert_close(cmd[:, :3], own[:, :3])
    # fingers close at step 5 and open at step 9: goal rows (demo step - 1) 3 and 7 are the last before each
    assert cost.gate_rows(q) == (3, 7)


def test_hold_until_the_grasp_frame_has_arrived():
    q = _panda_demos(n=1)[0]
    cost = make_cost("task_frame", num_keypoints=3, centres=3)
    grip = cost.grip_targets(q, torch.zeros(2))[1:]
    goal = Goal(torch.zeros(len(grip), 3, 3), grip=grip, gates=cost.gate_rows(q))
    at_gate = q[4].numpy()  # goal row 3 is demo step 4
    assert cost.hold(goal, 3, at_gate, 0.01) is None  # arrived: go on
    away = at_gate.copy()
    away[0] += 0.1  # ~5 cm off
    assert cost.hold(goal, 3, away, 0.01) == 3
    assert cost.hold(goal, 2, away, 0.01) is None  # not at a gate
    assert cost.hold(goal, 7, q[8].numpy(), 0.01) is None  # the release gate (row 7 is demo step 8)
    aside = q[8].numpy().copy()
    aside[0] += 0.1  # the base turned: off to the side of the release point
    assert cost.hold(goal, 7, aside, 0.01) == 7


def test_controller_waits_at_a_gate_then_moves_on():
    from visirl_planner.mpc import MpcController

    k, steps = 3, 12
    base = type(make_cost("weighted", num_keypoints=k))

    class Gated(base):
        arrived = False

        def hold(self, goal, step, q, tolerance, z=None):
            return None if self.arrived or step not in goal.gates else step

    cost = Gated(num_keypoints=k)
    goal = Goal(torch.arange(steps, dtype=torch.float32)[:, None, None].expand(steps, k, 3).clone(), gates=(4,))
    ctrl = MpcController(LinearDynamics(k), cost, MpcConfig(horizon=3, iterations=1, max_hold=3), goal)
    z, q = np.zeros((k, 3)), np.zeros(9)
    seen = []
    for _ in range(9):
        ctrl.act(z, q)
        seen.append((ctrl.goal_step - 1, ctrl.holding))  # the goal step this replan used
    # steps 0-3 run with the clock; step 4 would plan past the gate: it waits at 3 for max_hold = 3 replans,
    # then moves on
    assert seen == [(0, None), (1, None), (2, None), (3, None), (3, 4), (3, 4), (3, 4), (4, None), (5, None)]
    held = ctrl.goal.head(5).from_step(3)
    assert held.steps == 1 and float(held.z[0, 0, 0]) == 4.0  # while waiting: the gate row only
    ctrl.reset(goal)
    cost.arrived = True
    for _ in range(6):
        ctrl.act(z, q)
    assert ctrl.goal_step == 6 and ctrl.held == 0


def test_calibration_episodes_join_the_cube_locator_unless_they_never_grasp():
    from visirl_dynamics.data import DemoBatch

    q = _panda_demos(n=8, seed=3)
    k, size = 4, 96
    grasp = make_cost("task_frame", num_keypoints=k, image_size=size).grasp_points(q)[:, :2]
    z = torch.rand(len(q), q.shape[1], k, 3, generator=torch.Generator().manual_seed(2)) * size
    z[:, 0, 1, 0], z[:, 0, 1, 1] = grasp[:, 0] * 200, grasp[:, 1] * 200 + 40
    q_none = q[6:].clone()
    q_none[:, :, 7:] = 0.04  # these two never close their fingers
    calib = DemoBatch(torch.cat([z[3:6], z[6:]]), torch.cat([q[3:6], q_none]), [q.shape[1]] * 5, list("abcde"))
    cost = make_cost("task_frame", num_keypoints=k, image_size=size)
    cost.prepare(z[:3], q[:3], size, calibration=calib)
    assert cost.calibration_episodes == 6 and int(cost.locator_k) == 1
    torch.testing.assert_close(cost.locate(z[7, 0]), grasp[7], atol=5e-3, rtol=0)


def test_controller_retries_from_the_start_pose_with_a_new_goal():
    from visirl_planner.mpc import MpcController

    k, steps = 3, 12
    base = type(make_cost("weighted", num_keypoints=k))

    class Retrying(base):
        back = False

        def failed(self, goal, step, q):
            return step == 3

        def home_goal(self, goal, q_start):
            return Goal(torch.full((1, k, 3), -1.0), gates=(0,))

        def hold(self, goal, step, q, tolerance, z=None):
            return None if self.back or goal.z[0, 0, 0] != -1.0 else 0

    cost = Retrying(num_keypoints=k)
    made = []

    def regoal(z):
        made.append(np.asarray(z).copy())
        return Goal(torch.full((steps, k, 3), float(len(made))))

    first = Goal(torch.zeros(steps, k, 3))
    ctrl = MpcController(LinearDynamics(k), cost, MpcConfig(horizon=3, iterations=1, max_retries=1), first)
    ctrl.reset(first, regoal=regoal)
    z, q = np.zeros((k, 3)), np.zeros(9)
    for _ in range(4):  # goal steps 0..3: the attempt fails at step 3
        ctrl.act(z, q)
    assert ctrl.returning is not None and ctrl.retries == 1 and not made
    ctrl.act(z, q)  # still on the way back
    cost.back = True
    ctrl.act(z + 5, q)  # back at the start pose: a new goal from what is seen now, from its step 0
    assert len(made) == 1 and made[0][0, 0] == 5 and ctrl.returning is None and ctrl.goal.z[0, 0, 0] == 1.0
    assert ctrl.goal_step == 1  # that replan used the new goal's step 0
    for _ in range(4):
        ctrl.act(z, q)
    assert ctrl.returning is None and ctrl.retries == 1  # max_retries = 1: the second failure is not retried
    ctrl.reset(first)  # without regoal: no retries at all
    for _ in range(5):
        ctrl.act(z, q)
    assert ctrl.retries == 0 and ctrl.returning is None


def test_task_frame_sees_a_missed_grasp_by_its_fingers():
    q = _panda_demos(n=1)[0]
    cost = make_cost("task_frame", num_keypoints=3, centres=3)
    grip = cost.grip_targets(q, torch.zeros(2))[1:]
    goal = Goal(torch.zeros(len(grip), 3, 3), grip=grip, gates=cost.gate_rows(q))
    holding, empty = q[7].numpy().copy(), q[7].numpy().copy()
    holding[7:] = 0.025  # 5 cm: the cube between the fingers
    empty[7:] = 0.002
    g = goal.gates[0]
    assert not cost.failed(goal, g + 3, holding) and cost.failed(goal, g + 3, empty)
    assert not cost.failed(goal, g + 1, empty) and not cost.failed(goal, g + 6, empty)  # only just after closing
    home = cost.home_goal(goal, q[0].numpy())
    assert home.steps == 1 and home.gates == (0,) and cost.hold(home, 0, q[0].numpy(), 0.03) is None
    assert cost.hold(home, 0, q[6].numpy(), 0.001) == 0
