"""The points-frame costs and the end-effector MPC: roles from demos, goals in the objects' frames, progress, and
plans of end-effector actions through a known linear model of 3D keypoints."""

import numpy as np
import pytest
import torch

from visirl_planner.config import MpcConfig
from visirl_planner.costs import Trajectory
from visirl_planner.mpc import MpcController, PlanState, make_planner
from visirl_planner.points_frame import HAND_KEYPOINTS, point_roles
from visirl_planner.registry import make_cost
from visirl_testing.points_world import GRASP, K, T, LinearPoints, demo, demos

def test_roles_are_found_from_the_demonstrations_alone():
    z, q = demos()
    r = point_roles(z, q)
    assert r["cube"] == 0 and r["target"] == 1 and set(r["static"]) == {1, 2}
    assert sorted(r["hand"]) == [3, 4, 5][:HAND_KEYPOINTS]


@pytest.mark.parametrize("name", ["points_frame", "points_frame_weighted", "points_frame_time_dependent"])
def test_the_goal_is_the_nearest_demo_moved_onto_the_cube_and_then_the_target_seen_now(name):
    z, q = demos()
    cost = make_cost(name, num_keypoints=K)
    cost.prepare(z, q, 96)
    assert float(cost.mask[2]) == 0 and float(cost.mask[1]) == 1  # background not scored, the target is
    new_cube, new_target = np.array([0.6, 0.15, 0.025]), np.array([0.45, -0.1, 0.1])
    z_new, _ = demo(new_cube[:2], new_target[:2])
    goal = cost.episode_goal(z, q, torch.as_tensor(z_new[0], dtype=torch.float32))
    path = goal.aim["path"]
    i = goal.aim["demo"]
    assert i == int((z[:, 0, 0] - torch.as_tensor(new_cube, dtype=torch.float32)).norm(dim=-1).argmin())
    # At the grasp the hand is where the demo's hand was relative to its cube, now relative to the cube seen now.
    np.testing.assert_allclose(path[GRASP, 3:] - path[GRASP, 0], z[i, GRASP, 3:] - z[i, GRASP, 0], atol=1e-3)
    np.testing.assert_allclose(path[GRASP, 0], new_cube, atol=2e-3)
    # After the release the path is in the target's frame; the target keypoint stays where it is seen.
    np.testing.assert_allclose(path[-1, 0] - path[-1, 1], z[i, -1, 0] - z[i, -1, 1], atol=1e-3)
    np.testing.assert_allclose(path[:, 1], np.repeat(z_new[:1, 1], T, 0), atol=1e-6)
    assert goal.steps == T - 1 and goal.total == T - 1


def test_progress_is_monotone_windowed_and_follows_the_scene_not_the_clock():
    from visirl_planner.points_frame import PROGRESS_WINDOW

    z, q = demos()
    cost = make_cost("points_frame_weighted", num_keypoints=K)
    cost.prepare(z, q, 96)
    z0 = z[0, 0]
    goal = cost.episode_goal(z, q, z0)
    path, opening = goal.aim["path"], goal.aim["opening"]
    o = lambda t: np.r_[np.zeros(7), [float(opening[t]) / 2] * 2]  # noqa: E731
    assert cost.progress(goal, path[0].numpy(), o(0)) == 0
    assert cost.progress(goal, path[0].numpy(), o(0)) == 0  # a hand that does not move keeps the goal there
    assert cost.progress(goal, path[10].numpy(), o(10)) == PROGRESS_WINDOW  # at most the window per decision
    s = PROGRESS_WINDOW
    while s < 10:
        s = cost.progress(goal, path[10].numpy(), o(10))
    assert s == 10
    assert cost.progress(goal, path[2].numpy(), o(2)) == 10  # never back
    sub = cost.goal_from_progress(goal, 10)
    np.testing.assert_allclose(sub.z[0], path[11])  # plan step 1 aims at the step after the scene's


def test_the_end_effector_planner_moves_the_hand_keypoints_to_the_goal_within_the_action_bounds():
    z, q = demos()
    cost = make_cost("points_frame_weighted", num_keypoints=K)
    cost.prepare(z, q, 96)
    dyn = LinearPoints()
    planner = make_planner(dyn, MpcConfig(horizon=6, iterations=40, lr=0.1))
    assert planner.action_dim == 5 and torch.equal(planner.bounds, torch.ones(5))
    goal = cost.episode_goal(z, q, z[0, 0])
    state = PlanState(z[0, :1].clone(), q[0, :1].clone(), q[0, :1].clone())
    with torch.no_grad():
        start = float(cost.per_candidate(planner.rollout(state, torch.zeros(1, 6, 5)), goal))
    r = planner.plan(state, cost, goal)
    assert r.du.shape == (1, 6, 5) and float(r.du.abs().max()) <= 1 + 1e-6
    assert float(r.cost) < 0.5 * start
    # The controller executes the first action through the robot's IK (a joint command, not the action).
    from visirl_description.actions import ActionSpace
    from visirl_description.panda import REST_POSE

    ctrl = MpcController(dyn, cost, MpcConfig(horizon=6, iterations=10, lr=0.1), goal)
    q0 = np.r_[np.asarray(REST_POSE[:7]), 0.04, 0.04]
    cmd = ctrl.act(z[0, 0].numpy(), q0)
    np.testing.assert_allclose(cmd, ActionSpace().command(ctrl.last.du[0, 0].numpy(), q0), atol=1e-9)
    assert ctrl.follows_progress and goal.aim["progress"] >= 0


def test_the_cost_reads_no_forward_kinematics_and_its_gradient_matches_finite_differences():
    z, q = demos()
    cost = make_cost("points_frame", num_keypoints=K).double()
    cost.prepare(z, q, 96)
    assert "forward_kinematics" not in cost.scores
    goal = cost.episode_goal(z.double(), q.double(), z[0, 0].double())
    g = torch.Generator().manual_seed(0)
    traj = Trajectory(z[0, :5].double()[None] + 0.01 * torch.randn(1, 5, K, 3, generator=g, dtype=torch.float64),
                      q[0, :5].double()[None], torch.randn(1, 4, 5, generator=g, dtype=torch.float64))
    gz, _, _ = cost.trajectory_grad(traj, goal)
    eps = 1e-6
    bumped = traj.z.clone()
    bumped[0, 2, 3, 1] += eps
    fd = (cost(Trajectory(bumped, traj.q, traj.du), goal) - cost(traj, goal)) / eps
    assert float(gz[0, 2, 3, 1]) == pytest.approx(float(fd), rel=1e-4)


@pytest.mark.parametrize("name", ["points_frame", "points_frame_weighted", "points_frame_time_dependent"])
def test_the_points_frame_controller_plans_and_acts_with_forward_kinematics_disabled(no_kinematics, name):
    """Roles, goal, progress, plans and the command: none reads the robot's kinematic model in the cost (the
    actuator's IK turns the action into a joint command, as on a real arm)."""
    from visirl_description.panda import REST_POSE
    from visirl_planner.costs import keypoint_space

    z, q = demos()
    cost = make_cost(name, num_keypoints=K)
    cost.prepare(z, q, 96)
    assert keypoint_space(cost)
    ctrl = MpcController(LinearPoints(), cost, MpcConfig(horizon=4, iterations=3, lr=0.1),
                         cost.episode_goal(z, q, z[0, 0]))
    q0 = np.r_[np.asarray(REST_POSE[:7]), 0.04, 0.04]
    for t in range(3):
        cmd = ctrl.act(z[0, t].numpy(), q0)
        assert cmd.shape == (8,) and np.all(np.isfinite(cmd))


def test_opening_lead_holds_the_opening_target_at_the_rows_after_the_progress():
    """-1: each plan step scores its own goal row's finger opening (the demo's clock along the horizon); 0: every
    plan step the row just after the scene's progress, so a closing ahead in the goal does not close the fingers
    now; L: rows up to L ahead."""
    z, q = demos()
    g = torch.Generator().manual_seed(1)
    traj = Trajectory(z[0, :7][None], q[0, :7][None] + 0.01 * torch.rand(1, 7, 9, generator=g), torch.zeros(1, 6, 5))
    costs = {}
    for lead in (-1, 0, 2):
        cost = make_cost("points_frame_weighted", num_keypoints=K, opening_lead=lead)
        cost.prepare(z, q, 96)
        cost.mask.zero_()  # the opening term alone
        costs[lead] = cost
    goal = costs[-1].demo_goal(z[:1], q[:1]).from_step(GRASP - 3)  # the closing is within the plan's 6 steps
    from visirl_planner.task_frame import finger_opening

    o = finger_opening(traj.q[0, 1:])
    rows = finger_opening(goal.joints_per_step(6))[0]  # a batch of one demo
    assert float(rows[0] - rows[-1]) > 0.01  # the goal closes within the horizon
    w = float(torch.nn.functional.softplus(costs[0].psi_open.detach()))
    for lead, idx in ((-1, [0, 1, 2, 3, 4, 5]), (0, [0] * 6), (2, [0, 1, 2, 2, 2, 2])):
        want = w * ((o - rows[idx]) ** 2).sum() / 0.01 ** 2  # no action: no action penalty
        assert float(costs[lead].per_candidate(traj, goal)[0]) == pytest.approx(float(want), rel=1e-5), lead
