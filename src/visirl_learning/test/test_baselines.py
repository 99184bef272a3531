"""The baselines on small cases: behaviour cloning learns the demonstrated commands, feature matching closes the
gap between the planner's and the expert's feature expectations."""

import numpy as np
import pytest
import torch

from visirl_dynamics.data import DemoBatch
from visirl_learning.baselines import BcConfig, FmConfig, load_bc, train_bc, train_fm
from visirl_planner.registry import load_cost
from visirl_testing.linear_dynamics import LinearDynamics


def test_bc_learns_the_demonstrated_commands(tmp_path):
    from visirl_dynamics.data import Sequence

    rng = np.random.default_rng(0)
    seqs = []
    for e in range(6):
        z = rng.uniform(10, 50, (20, 3, 3)).astype(np.float32)
        q = rng.normal(0, 0.3, (20, 9))
        u = q[:, :8] + 0.05 * np.tanh(z[:, 0, :1] / 30 - 1)  # command: a function of what is seen
        seqs.append(Sequence(f"d{e}@0", z, q, u, np.zeros((20, 3)), np.zeros((20, 3)), ["a"] * 20))
    rec = train_bc(seqs, tmp_path / "bc.safetensors", BcConfig(iterations=300, hidden=32), 64, progress=False)
    assert rec["curve"][-1][1] < 0.3 * rec["curve"][0][1]
    policy = load_bc(tmp_path / "bc.safetensors")
    z, q = torch.from_numpy(seqs[0].z[:1]), torch.from_numpy(seqs[0].q[:1]).float()
    torch.testing.assert_close(policy(z, q, q)[0].detach().numpy().astype(np.float64),
                               seqs[0].u[0] - seqs[0].q[0, :8], atol=0.02, rtol=0)


def test_feature_matching_moves_towards_the_expert_features(tmp_path):
    dyn = LinearDynamics(3)
    g = torch.Generator().manual_seed(0)
    z0 = 20 + 20 * torch.rand(4, 3, 3, generator=g)
    du = torch.zeros(4, 5, 8)
    du[..., :2] = 0.05
    z, q = dyn.rollout(z0, torch.zeros(4, 9), torch.zeros(4, 9), du)
    demos = DemoBatch(z, q, [6] * 4, [f"d{i}" for i in range(4)])
    rec = train_fm(dyn, demos, tmp_path / "fm.safetensors", FmConfig(iterations=6, plan_iterations=20), progress=False)
    dist = [d for _, d in rec["feature_distance"]]
    # the projection method never moves mu_bar away from mu_E, and here it closes most of the gap (0.077 -> 0.005)
    assert len(rec["curve"]) == 7 and all(b <= a + 1e-6 for a, b in zip(dist, dist[1:]))
    assert dist[-1] < 0.2 * dist[0], dist
    cost = load_cost(tmp_path / "fm.safetensors")
    assert torch.all(cost.phi >= 0) and float(cost.phi.max()) == pytest.approx(1.0)
