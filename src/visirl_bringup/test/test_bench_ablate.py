"""bench ablate: the replaced parts behave as their rows say, and the table pairs each row with the trained one."""

from types import SimpleNamespace

import pytest
import torch

from visirl_bringup.bench_ablate import (NoChangeDynamics, ShuffledActionDynamics, ablation_rows,
                                         keypoint_terms_off)


def _model():
    from visirl_dynamics.config import DynamicsConfig
    from visirl_dynamics.model import DynamicsModel

    torch.manual_seed(0)
    m = DynamicsModel(DynamicsConfig(num_keypoints=4, hidden=16, ensemble=2, state="points", actions="cartesian"))
    with torch.no_grad():
        m.in_mean.uniform_(-0.5, 0.5)
        m.in_std.uniform_(0.5, 2.0)
        m.out_std.uniform_(0.01, 0.1)
    return m


def test_the_no_change_model_keeps_the_state_and_gives_the_plan_no_gradient():
    m = NoChangeDynamics(_model())
    z0, q0 = torch.rand(2, 4, 3), torch.rand(2, 9)
    a = torch.rand(2, 5, 5, requires_grad=True)
    z, q = m.rollout(z0, q0, q0, a)
    assert z.shape == (2, 6, 4, 3) and q.shape == (2, 6, 9)
    assert torch.equal(z[:, -1], z0) and torch.equal(q[:, -1], q0)
    (g,) = torch.autograd.grad(z.sum() + q.sum(), a)
    assert torch.count_nonzero(g) == 0


def test_the_shuffled_model_answers_actions_drawn_from_its_data_not_the_plan():
    model = _model()
    m = ShuffledActionDynamics(model, seed=3)
    z0, q0 = torch.rand(1, 4, 3), torch.rand(1, 9)
    a1, a2 = torch.zeros(1, 3, 5), torch.ones(1, 3, 5)
    z1, _ = ShuffledActionDynamics(model, seed=3).rollout(z0, q0, q0, a1)
    z2, _ = ShuffledActionDynamics(model, seed=3).rollout(z0, q0, q0, a2)
    torch.testing.assert_close(z1, z2)  # the plan does not matter, only the seeded draws
    z3, _ = model.rollout(z0, q0, q0, a1)
    assert not torch.allclose(z1, z3)  # and it is not the model under the plan's actions
    assert m.action_dim == 5


def test_keypoint_terms_off_zeroes_only_the_keypoint_weights():
    from visirl_planner.registry import make_cost

    cost = make_cost("points_frame_weighted", num_keypoints=4)
    keypoint_terms_off(cost)
    assert float(cost.mask.abs().sum()) == 0 and float(cost.psi_open) != 0
    paper = keypoint_terms_off(make_cost("weighted", num_keypoints=4))
    assert float(paper.phi.abs().sum()) == 0


def test_rows_pair_each_ablation_with_the_trained_policy():
    ep = lambda ok: [SimpleNamespace(success=bool(x)) for x in ok]  # noqa: E731
    rows = ablation_rows({"trained": ep([1] * 12 + [0] * 8), "no_change": ep([0] * 20),
                          "untrained": ep([1] * 12 + [0] * 8)})
    assert [r["row"] for r in rows] == ["trained", "no_change", "untrained"]
    assert rows[0]["successes"] == 12 and "p" not in rows[0]
    assert rows[1]["only_trained"] == 12 and rows[1]["only_this"] == 0
    assert rows[1]["p"] == pytest.approx(2 / 2 ** 12)
    assert rows[2]["p"] == 1.0
    lo, hi = rows[0]["ci95"]
    assert lo < 0.6 < hi
