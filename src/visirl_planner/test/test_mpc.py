"""Planners on toy linear dynamics: costs go down, gradients through the inner loop are right, limits hold."""

import numpy as np
import pytest
import torch

from visirl_planner.config import MpcConfig
from visirl_planner.registry import COSTS, make_cost
from visirl_planner.costs import Cost, Goal, Trajectory
from visirl_planner.mpc import GradientMPC, MpcController, PlanState, make_planner
from visirl_testing.linear_dynamics import LinearDynamics

K = 3


def _problem(b=1):
    dyn = LinearDynamics()
    z0 = torch.full((b, K, 3), 32.0)
    target_du = torch.tensor([0.1, -0.1, 0.05, 0.0, 0.1, -0.05, 0.1, 0.0])
    goal = Goal((z0[0] + (3 * target_du @ dyn.B).reshape(K, 3))[None])  # reachable in 3 steps
    return dyn, PlanState(z0, torch.zeros(b, 9), torch.zeros(b, 9)), goal


@pytest.mark.parametrize("planner,optimizer", [("gradient", "gd"), ("gradient", "adam"), ("gradient", "ngd"),
                                               ("cem", "adam")])
def test_planners_drive_a_quadratic_cost_down(planner, optimizer):
    dyn, state, goal = _problem()
    cost = make_cost("keypoint_goal", num_keypoints=K, action_weight=0.0)
    cfg = MpcConfig(planner=planner, optimizer=optimizer, horizon=5, iterations=60, lr=0.05 if optimizer == "adam" else 0.01,
                    population=128, elites=12)
    p = make_planner(dyn, cfg)
    start = float(cost.per_candidate(p.rollout(state, torch.zeros(1, 5, 8)), goal))
    r = p.plan(state, cost, goal)
    assert float(r.cost) < 0.05 * start
    assert torch.all(r.du.abs() <= p.bounds + 1e-6)


def test_normalised_gradient_steps_are_scale_free_and_move_lr_in_rms():
    dyn, state, goal = _problem(b=2)
    cost = make_cost("keypoint_goal", num_keypoints=K, action_weight=0.0)
    mpc = GradientMPC(dyn, MpcConfig(optimizer="ngd", horizon=4, iterations=1, lr=0.03, lr_decay=False,
                                     max_joint_step=10.0, max_finger_step=10.0))  # no clipping
    du = mpc.optimize(state, cost, goal)
    torch.testing.assert_close(du.pow(2).mean((1, 2)).sqrt(), torch.full((2,), 0.03))  # per plan

    class Times10(type(cost)):
        def per_candidate(self, traj, goal):
            return 10.0 * super().per_candidate(traj, goal)

        def forward(self, traj, goal):
            return self.per_candidate(traj, goal).sum()

    ten = Times10(num_keypoints=K, action_weight=0.0)
    ten.load_state_dict(cost.state_dict())
    torch.testing.assert_close(mpc.optimize(state, ten, goal), du)  # the cost's scale does not matter


def test_gradient_through_inner_steps_matches_finite_differences():
    """d(outer loss)/d(psi) through N inner gradient steps (create_graph), the bi-level IRL gradient."""

    class Weighted(Cost):
        def __init__(self):
            super().__init__()
            self.psi = torch.nn.Parameter(torch.tensor([1.0, 0.5, 2.0], dtype=torch.float64))

        def per_candidate(self, traj, goal):
            d = (traj.z[:, 1:, :, :2] - goal.per_step(traj.z.shape[1] - 1)[:, :, :2].to(traj.z)).pow(2).sum(-1)
            return (d * self.psi).sum((-1, -2)) / 64 ** 2 + 1e-2 * traj.du.pow(2).sum((-1, -2))

        def forward(self, traj, goal):
            return self.per_candidate(traj, goal).sum()

    dyn, state, goal = _problem()
    dyn.B = dyn.B.double()
    state = PlanState(state.z.double(), state.q.double(), state.q_prev.double())
    goal = Goal(goal.z.double())
    cost = Weighted()
    mpc = GradientMPC(dyn, MpcConfig(optimizer="gd", horizon=4, iterations=5, lr=0.002, max_joint_step=10.0))
    demo = torch.full((1, 5, K, 3), 30.0, dtype=torch.float64)

    def outer():
        du = mpc.optimize(state, cost, goal, create_graph=True)
        z, _ = dyn.rollout(state.z, state.q, state.q_prev, du)
        return (z[..., :2] - demo[..., :2]).pow(2).sum()

    (g,) = torch.autograd.grad(outer(), cost.psi)
    eps = 1e-6
    for i in range(3):
        with torch.no_grad():
            cost.psi[i] += eps
        up = outer().item()
        with torch.no_grad():
            cost.psi[i] -= 2 * eps
        down = outer().item()
        with torch.no_grad():
            cost.psi[i] += eps
        fd = (up - down) / (2 * eps)
        assert abs(fd - float(g[i])) <= 1e-4 * max(1.0, abs(fd)), (i, fd, float(g[i]))
    assert float(g.abs().sum()) > 0


def test_controller_commands_stay_within_joint_limits_and_warm_start():
    from visirl_description.panda import COMMAND_LOWER, COMMAND_UPPER

    dyn, state, goal = _problem()
    ctrl = MpcController(dyn, make_cost("keypoint_goal", num_keypoints=K),
                         MpcConfig(horizon=4, iterations=5, max_joint_step=5.0), goal)
    q = COMMAND_UPPER.copy().tolist() + [0.04]  # at the upper limits: any step up must be clamped
    plan, seen = ctrl.planner.plan, []
    ctrl.planner.plan = lambda st, cost, g, warm: seen.append(warm) or plan(st, cost, g, warm)
    plans = []
    for _ in range(3):
        cmd = ctrl.act(np.full((K, 3), 32.0), np.asarray(q))
        plans.append(ctrl.last.du.clone())
        assert cmd.shape == (8,) and np.all(cmd <= COMMAND_UPPER + 1e-9) and np.all(cmd >= COMMAND_LOWER - 1e-9)
    assert ctrl.t == 3
    # The first plan starts cold; each later one from the previous plan (contents: the next test).
    assert seen[0] is None and all(w is not None and w.shape == p.shape for w, p in zip(seen[1:], plans))


@pytest.mark.parametrize("commands", [True, False])
def test_warm_start_keeps_the_absolute_commands_the_arm_did_not_reach(commands):
    dyn, state, goal = _problem()
    ctrl = MpcController(dyn, make_cost("keypoint_goal", num_keypoints=K),
                         MpcConfig(horizon=4, iterations=5, warm_start_commands=commands), goal)
    seen = []
    plan = ctrl.planner.plan
    ctrl.planner.plan = lambda st, cost, g, warm: seen.append(warm) or plan(st, cost, g, warm)
    q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785, 0.04, 0.04])
    ctrl.act(np.full((K, 3), 32.0), q0)
    du = ctrl.last.du.clone()
    q1 = q0.copy()
    q1[:7] += 0.5 * du[0, 0, :7].numpy()  # the arm got half way; the fingers did not move (blocked)
    ctrl.act(np.full((K, 3), 32.0), q1)
    warm = seen[1][0]
    torch.testing.assert_close(warm[1:], torch.cat([du[0, 2:], du[0, -1:]]))  # later steps: shifted as before
    if commands:  # the second planned command, absolute, from where the arm is now
        expected = torch.as_tensor(q0[:8]) + du[0, 0] + du[0, 1] - torch.as_tensor(q1[:8])
        torch.testing.assert_close(warm[0], expected.to(warm.dtype))
    else:
        torch.testing.assert_close(warm[0], du[0, 1])


def test_costs_registry_and_goal_helpers():
    assert "keypoint_goal" in COSTS
    with pytest.raises(ValueError, match="unknown cost 'nope'"):
        make_cost("nope")
    demo = torch.tensor([[[10.0, 10.0, 1.0]], [[12.0, 15.0, 1.0]]])
    rel = Goal.relative(demo, torch.tensor([[20.0, 30.0, 0.5]]))
    batched = Goal.relative(torch.stack([demo, demo + 1]), torch.tensor([[[20.0, 30.0, 0.5]], [[0.0, 0.0, 0.0]]]))
    torch.testing.assert_close(batched.z[0], rel.z)
    assert batched.per_step(4).shape == (2, 4, 1, 3) and batched.final().shape == (2, 1, 3)
    torch.testing.assert_close(rel.z[:, 0, :2], torch.tensor([[20.0, 30.0], [22.0, 35.0]]))
    assert rel.per_step(4).shape == (4, 1, 3)  # a short goal repeats its last step
    with pytest.raises(ValueError, match="Goal"):
        Goal(torch.zeros(3, 2))
    traj = Trajectory(torch.zeros(2, 3, K, 3), torch.zeros(2, 3, 9), torch.zeros(2, 2, 8))
    c = make_cost("keypoint_goal", num_keypoints=K)(traj, Goal(torch.zeros(1, K, 3)))
    assert float(c) == 0.0


def test_config_validation():
    with pytest.raises(ValueError, match="planner"):
        MpcConfig(planner="random")
    with pytest.raises(ValueError, match="optimizer"):
        MpcConfig(optimizer="sgd")


def test_closed_form_cost_gradient_equals_autograd():
    g = torch.Generator().manual_seed(2)
    traj = Trajectory(torch.rand(2, 5, K, 3, generator=g) * 64, torch.rand(2, 5, 9, generator=g),
                      torch.randn(2, 4, 8, generator=g))
    goal = Goal(torch.rand(3, K, 3, generator=g) * 64, torch.rand(3, 9, generator=g))
    cost = make_cost("keypoint_goal", num_keypoints=K, keypoint_weights=[1.0, 0.5, 2.0], joint_weight=3.0)
    closed = cost.trajectory_grad(traj, goal)
    auto = Cost.trajectory_grad(cost, traj, goal)  # the generic autograd version
    for a, b in zip(closed, auto):
        torch.testing.assert_close(a, b)


def test_within_data_penalty_and_its_gradient():
    from visirl_dynamics.config import DynamicsConfig
    from visirl_dynamics.model import DynamicsModel
    from visirl_planner.costs import WithinData

    dyn = DynamicsModel(DynamicsConfig(num_keypoints=K, hidden=8, ensemble=1))
    g = torch.Generator().manual_seed(4)
    traj = Trajectory(torch.rand(2, 4, K, 3, generator=g) * 64, 3 * torch.randn(2, 4, 9, generator=g),
                      torch.randn(2, 3, 8, generator=g))
    goal = Goal(torch.rand(1, K, 3, generator=g) * 64)
    cost = WithinData(make_cost("keypoint_goal", num_keypoints=K), dyn, weight=5.0)
    inside = Trajectory(traj.z, torch.zeros(2, 4, 9), traj.du)  # at the data mean: no penalty
    torch.testing.assert_close(cost.per_candidate(inside, goal), cost.inner.per_candidate(inside, goal))
    assert torch.all(cost.per_candidate(traj, goal) > cost.inner.per_candidate(traj, goal))
    for a, b in zip(cost.trajectory_grad(traj, goal), Cost.trajectory_grad(cost, traj, goal)):
        torch.testing.assert_close(a, b)
