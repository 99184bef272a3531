"""Bi-level IRL of the points_frame costs on the controller's own problem (windows from each demo step, planned
as the controller plans them), through a known linear model of 3D keypoints under end-effector actions."""

import numpy as np
import pytest
import torch

from visirl_planner.registry import make_cost
from visirl_testing.gradients import assert_gradient_matches_finite_differences
from visirl_testing.points_world import K, T, LinearPoints, demos as toy_demos


def test_irl_plans_windows_as_the_controller_does_and_lowers_its_loss():
    from visirl_dynamics.data import DemoBatch
    from visirl_learning.irl import BilevelIrl, IrlConfig

    z, q = toy_demos()
    demos = DemoBatch(z, q, [T] * len(z), [f"d{i}" for i in range(len(z))])
    cfg = IrlConfig(cost="points_frame_weighted", inner_horizon=4, inner_steps=4, inner_optimizer="adam",
                    inner_lr=0.1, inner_lr_decay=True, window_starts=3, outer_lr=0.05)
    cost = make_cost("points_frame_weighted", num_keypoints=K)
    cost.prepare(z, q, 96)
    irl = BilevelIrl(LinearPoints(), cost, cfg, 4)
    goal = cost.demo_goal(z, q)
    np.testing.assert_allclose(irl.goal_at(goal, 5).z[:, 0], z[:, 6])  # from demo step 5, plan step 1 aims at 6
    optim = torch.optim.Adam(cost.parameters(), lr=cfg.outer_lr)
    first = float(irl.loss(demos, create_graph=False))
    for _ in range(15):
        loss = irl.loss(demos)
        optim.zero_grad()
        loss.backward()
        optim.step()
    assert np.isfinite(first) and float(irl.loss(demos, create_graph=False)) < first
    assert cost.psi.grad is not None and cost.psi_open.grad is not None


@pytest.mark.parametrize("name", ["points_frame", "points_frame_weighted", "points_frame_time_dependent"])
def test_the_outer_irl_gradient_through_the_inner_plans_matches_finite_differences(name):
    from visirl_dynamics.data import DemoBatch
    from visirl_learning.irl import BilevelIrl, IrlConfig

    z, q = (x.double() for x in toy_demos(n=3))
    demos = DemoBatch(z, q, [T] * len(z), [f"d{i}" for i in range(len(z))])
    cfg = IrlConfig(cost=name, inner_horizon=3, inner_steps=3, inner_optimizer="adam", inner_lr=0.05,
                    inner_lr_decay=True, window_starts=0)
    kw = {"horizon": T - 1} if name.endswith("time_dependent") else {"centres": 3} if name == "points_frame" else {}
    cost = make_cost(name, num_keypoints=K, **kw).double()
    cost.prepare(z, q, 96)
    with torch.no_grad():  # a generic point, not the symmetric initial one
        for p in cost.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=torch.Generator().manual_seed(1), dtype=p.dtype))
    irl = BilevelIrl(LinearPoints(), cost, cfg, 3)
    demos_short = DemoBatch(z[:, :8], q[:, :8], [8] * len(z), demos.names)
    for param in (cost.psi, cost.psi_open):
        assert_gradient_matches_finite_differences(lambda graph: irl.loss(demos_short, create_graph=graph), param,
                                                   points=3)
