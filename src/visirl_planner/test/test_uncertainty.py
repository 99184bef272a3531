"""The uncertainty-aware planner's penalty: the learned dynamics ensemble's disagreement along a plan."""

import pytest
import torch

from visirl_dynamics.config import DynamicsConfig
from visirl_dynamics.model import DynamicsModel
from visirl_planner.config import MpcConfig
from visirl_planner.costs import EnsembleDisagreement, Goal, Trajectory
from visirl_planner.mpc import GradientMPC, MpcController, PlanState
from visirl_planner.registry import make_cost

K = 4


def _model(spread: float) -> DynamicsModel:
    """An ensemble of members with the same hidden layers whose last layers are their mean plus `spread` times
    their own difference from it: spread 0, identical members; the larger, the more they disagree (the same mean
    prediction)."""
    torch.manual_seed(0)
    model = DynamicsModel(DynamicsConfig(num_keypoints=K, image_size=64, hidden=16, ensemble=3))
    with torch.no_grad():
        for p in [*model.weights[:-1], *model.biases[:-1]]:
            p.copy_(p[:1].expand_as(p))  # the same hidden layers in every member
        for p in (model.weights[-1], model.biases[-1]):
            p.add_(0.1 * torch.randn_like(p))  # last layers that differ
            mean = p.mean(0, keepdim=True)
            p.copy_(mean + spread * (p - mean))
    return model


def _traj(b=2, t=3):
    g = torch.Generator().manual_seed(1)
    return Trajectory(20 + 20 * torch.rand(b, t + 1, K, 3, generator=g), 0.1 * torch.randn(b, t + 1, 9, generator=g),
                      0.05 * torch.randn(b, t, 8, generator=g), 64)


def test_the_penalty_grows_with_the_ensembles_disagreement():
    traj = _traj()
    goal = Goal(torch.zeros(1, K, 3))
    base = make_cost("keypoint_goal", num_keypoints=K)
    values = []
    for spread in (0.0, 0.5, 1.0, 2.0):
        cost = EnsembleDisagreement(base, _model(spread), weight=1.0)
        d = cost.disagreement(traj)
        assert d.shape == (2, 3) and torch.isfinite(d).all()
        values.append(float(d.sum().detach()))
        extra = cost.per_candidate(traj, goal) - base.per_candidate(traj, goal)
        torch.testing.assert_close(extra, d.sum(-1))
    assert values[0] == pytest.approx(0.0, abs=1e-8)  # members that agree: no penalty
    assert values[1] < values[2] < values[3]
    assert values[3] == pytest.approx(4 * values[2], rel=1e-4)  # the last layer is linear: variance ~ spread^2


def test_the_penalty_passes_gradients_to_the_plan_and_the_controller_applies_it():
    model = _model(2.0)
    cost = EnsembleDisagreement(make_cost("keypoint_goal", num_keypoints=K), model, weight=1.0)
    state = PlanState(20 + 20 * torch.rand(1, K, 3), torch.zeros(1, 9), torch.zeros(1, 9))
    goal = Goal(state.z[0][None] + 5.0)
    mpc = GradientMPC(model, MpcConfig(horizon=3, iterations=1))
    du = 0.05 * torch.ones(1, 3, 8)
    g = mpc.gradient(state, cost, goal, du, create_graph=False)  # the hand-written reverse pass of the model
    g_auto = mpc.gradient(state, cost, goal, du, create_graph=True)  # autograd all the way
    torch.testing.assert_close(g, g_auto, rtol=1e-4, atol=1e-5)
    assert float((g - mpc.gradient(state, cost.inner, goal, du, create_graph=False)).abs().max()) > 0
    ctrl = MpcController(model, make_cost("keypoint_goal", num_keypoints=K),
                         MpcConfig(horizon=3, iterations=1, disagreement_weight=0.5), goal)
    assert isinstance(ctrl.cost, EnsembleDisagreement) and ctrl.cost.weight == 0.5
    with pytest.raises(ValueError, match="disagreement_weight"):
        MpcConfig(disagreement_weight=-1.0)
