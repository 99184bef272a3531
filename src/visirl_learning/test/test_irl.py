"""Bi-level IRL: the outer gradient through the inner steps, cost invariances, a tiny run, resume, bad input."""

from pathlib import Path

import numpy as np
import pytest
import torch

from visirl_dynamics.data import Sequence
from visirl_planner.costs import Goal, Trajectory
from visirl_planner.registry import make_cost
from visirl_learning.irl import BilevelIrl, IrlConfig, train_irl
from visirl_dynamics.data import DemoBatch, make_demo_batch
from visirl_planner.registry import load_cost
from visirl_testing.gradients import assert_gradient_matches_finite_differences
from visirl_testing.linear_dynamics import LinearDynamics

K = 3
LEARNABLE = ["weighted", "time_dependent", "rbf", "relational", "task_frame", "keypoint_frame", "keypoint_frame_weighted",
             "keypoint_frame_time_dependent"]  # on image keypoints, here; the points_frame costs: test_points_frame.py
POINTS = ["points_frame", "points_frame_weighted", "points_frame_time_dependent"]


def _demos(dyn, n=4, steps=6, seed=0, dtype=torch.float32):
    """Demos of the toy world: each start elsewhere, the same relative motion (a constant command)."""
    g = torch.Generator().manual_seed(seed)
    z0 = 20 + 20 * torch.rand(n, K, 3, generator=g, dtype=dtype)
    z0[..., 2] = 1
    du = torch.zeros(n, steps - 1, 8, dtype=dtype)
    du[..., :3] = torch.tensor([0.05, -0.03, 0.02], dtype=dtype)
    z, q = dyn.rollout(z0, torch.zeros(n, 9, dtype=dtype), torch.zeros(n, 9, dtype=dtype), du)
    return DemoBatch(z, q, [steps] * n, [f"d{i}" for i in range(n)])


@pytest.mark.parametrize("variant", [{}, {"joint_loss_weight": 0.5}, {"inner_optimizer": "ngd"},
                                     {"inner_optimizer": "adam", "inner_lr_decay": True, "inner_horizon": 2}],
                         ids=["paper", "joint_loss", "ngd", "mpc_windows"])
@pytest.mark.parametrize("name", LEARNABLE)
def test_outer_gradient_through_inner_steps_matches_finite_differences(name, variant):
    dyn = LinearDynamics(K, dtype=torch.float64)
    demos = _demos(dyn, dtype=torch.float64)
    cfg = IrlConfig(cost=name, inner_steps=3, inner_lr=0.05, max_joint_step=10.0, **variant)
    kw = {"horizon": 5} if "time_dependent" in name else {"centres": 3} if name in ("rbf", "relational", "task_frame", "keypoint_frame") else {}
    cost = make_cost(name, num_keypoints=K, **kw).double()
    with torch.no_grad():  # a generic point, not the symmetric initial one
        for p in cost.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=torch.Generator().manual_seed(1), dtype=p.dtype))
    irl = BilevelIrl(dyn, cost, cfg, horizon=5)
    param = next(iter(cost.parameters()))
    assert_gradient_matches_finite_differences(lambda graph: irl.loss(demos, create_graph=graph), param, points=4)


def test_window_irl_plans_the_controllers_problem_from_demo_steps():
    """inner_horizon > 0: H-step plans from demo steps with the MPC's optimiser; each window's plan is what
    GradientMPC.optimize returns for that start and the goal seen from there, and the loss is their mean error."""
    from visirl_planner.mpc import PlanState

    dyn = LinearDynamics(K, dtype=torch.float64)
    demos = _demos(dyn, steps=6, dtype=torch.float64)
    cfg = IrlConfig(cost="rbf", inner_optimizer="adam", inner_steps=3, inner_lr=0.05, inner_lr_decay=True,
                    inner_horizon=2, window_starts=0, rbf_centres=3)
    cost = make_cost("rbf", num_keypoints=K, centres=3).double()
    irl = BilevelIrl(dyn, cost, cfg, horizon=5)
    assert irl.window_starts(demos, step=7) == [0, 1, 2, 3, 4]
    loss = irl.loss(demos, create_graph=False)
    goal = cost.demo_goal(demos.z, demos.q)
    expect = []
    for t in range(5):
        h = min(2, 5 - t)
        mpc = irl.planner(h)
        assert mpc.cfg.optimizer == "adam" and mpc.cfg.lr_decay and mpc.cfg.iterations == 3
        state = PlanState(demos.z[:, t], demos.q[:, t], demos.q[:, max(t - 1, 0)])
        du = mpc.optimize(state, cost, goal.from_step(t))
        z_hat, _ = dyn.rollout(state.z, state.q, state.q_prev, du)
        expect.append(((z_hat[:, 1:, :, :2] - demos.z[:, t + 1: t + 1 + h, :, :2]) / 64).pow(2).sum((1, 2, 3)).mean())
    torch.testing.assert_close(loss, torch.stack(expect).mean())
    drawn = IrlConfig(cost="rbf", inner_horizon=2, window_starts=2, seed=3)
    few = BilevelIrl(dyn, cost, drawn, horizon=5)
    assert few.window_starts(demos, 11) == few.window_starts(demos, 11) and len(few.window_starts(demos, 11)) == 2
    with pytest.raises(ValueError, match="inner_horizon"):
        IrlConfig(inner_horizon=-1)


def test_joint_loss_term_adds_the_joint_error_of_the_inner_plan():
    dyn = LinearDynamics(K, dtype=torch.float64)
    demos = _demos(dyn, dtype=torch.float64)
    cost = make_cost("weighted", num_keypoints=K).double()
    plain = BilevelIrl(dyn, cost, IrlConfig(cost="weighted"), horizon=5)
    joint = BilevelIrl(dyn, cost, IrlConfig(cost="weighted", joint_loss_weight=2.0), horizon=5)
    _, q_hat = plain.predict(demos, create_graph=False)
    err = (q_hat[..., :7] - demos.q[..., :7]).pow(2).sum((1, 2)).mean()
    assert float(err) > 0
    torch.testing.assert_close(joint.loss(demos, False), plain.loss(demos, False) + 2.0 * err)
    with pytest.raises(ValueError, match="joint_loss_weight"):
        IrlConfig(joint_loss_weight=-1.0)


@pytest.mark.parametrize("name", LEARNABLE)
def test_costs_are_differentiable_in_psi_and_translation_invariant(name):
    """Image-space costs: invariant to moving the whole scene, not to moving the plan alone. task_frame: reads
    joints and grasp-frame targets only (its own test of what it reads)."""
    g = torch.Generator().manual_seed(3)
    traj = Trajectory(torch.rand(2, 5, K, 3, generator=g) * 64, torch.rand(2, 5, 9, generator=g),
                      0.1 * torch.randn(2, 4, 8, generator=g))
    goal = Goal(torch.rand(2, 4, K, 3, generator=g) * 64, grip=torch.rand(2, 4, 4, generator=g))
    cost = make_cost(name, num_keypoints=K)
    c = cost(traj, goal)
    grads = torch.autograd.grad(c, list(cost.parameters()))
    assert all(torch.isfinite(x).all() and x.abs().sum() > 0 for x in grads)
    shift = torch.tensor([7.0, -4.0, 0.0])  # the whole scene moves in the image: relative demos see no change
    moved = cost(Trajectory(traj.z + shift, traj.q, traj.du), Goal(goal.z + shift, grip=goal.grip))
    torch.testing.assert_close(moved, c, rtol=1e-4, atol=1e-5)
    one = traj.z.clone()
    one[..., 0, :2] += 5.0  # one planned keypoint moves, nothing else
    plan_only = cost(Trajectory(one, traj.q, traj.du), goal)
    other_joints = cost(Trajectory(traj.z, traj.q + 0.3, traj.du), goal)
    if cost.uses_keypoints:
        # so the invariance is not vacuous: the cost does read the keypoints, relative to the goal
        assert float((plan_only - c).abs()) > 1e-3 * float(c.abs())
    else:
        # task_frame scores the planned joints (forward kinematics) against the goal's grasp-frame targets:
        # keypoints do not enter at all, joints and the targets do
        torch.testing.assert_close(plan_only, c)
        torch.testing.assert_close(cost(Trajectory(torch.rand_like(traj.z) * 64, traj.q, traj.du), goal), c)
        assert float((other_joints - c).abs()) > 1e-3 * float(c.abs())
        moved_target = goal.grip.clone()
        moved_target[..., 0] += 0.05
        assert float((cost(traj, Goal(goal.z, grip=moved_target)) - c).abs()) > 1e-3 * float(c.abs())


def test_learnable_cost_list_matches_the_registry():
    from visirl_learning.config import LEARNABLE_COSTS
    from visirl_planner.registry import COSTS

    assert sorted(LEARNABLE_COSTS) == sorted(n for n in COSTS if n != "keypoint_goal") == sorted(LEARNABLE + POINTS)


def test_rbf_cost_is_defined_for_any_horizon():
    cost = make_cost("rbf", num_keypoints=K, centres=4)
    for steps in (1, 3, 10, 40):
        assert cost.weights(steps).shape == (steps, K, 2)


@pytest.mark.parametrize("name", LEARNABLE)
def test_tiny_irl_run_lowers_the_loss_and_resumes_exactly(name, tmp_path):
    dyn = LinearDynamics(K)
    demos = _demos(dyn, n=5)
    # keypoint_frame measures keypoints in units of 2 px, not of the image side: its action gradients are ~30x
    # larger, and the paper's plain inner step saturates at the action bound (no gradient in psi) unless smaller
    inner_lr = 0.005 if name.startswith("keypoint_frame") else 0.05
    cfg = IrlConfig(cost=name, iterations=60, outer_lr=0.05, inner_steps=2, inner_lr=inner_lr, checkpoint_every=20,
                    threads=1, rbf_centres=3)
    rec = train_irl(dyn, demos, tmp_path / "a.safetensors", cfg, held_out=_demos(dyn, n=3, seed=9), progress=False)
    assert rec["final_loss"] < 0.9 * rec["initial_loss"], rec
    if name == "task_frame":  # joint-space goals: the toy's demos all have the same joint path, so held-out
        # demos score like the training ones (its loss is not monotonic at this lr: compare with the start)
        assert rec["val_curve"][-1][1] < 0.95 * rec["initial_loss"]
    elif name != "relational":  # (its pair-distance targets do not transfer between the toy's random layouts)
        assert rec["val_curve"][-1][1] < rec["val_curve"][0][1] * 1.05
    train_irl(dyn, demos, tmp_path / "b.safetensors", cfg, progress=False, stop_after=20)
    train_irl(dyn, demos, tmp_path / "b.safetensors", cfg, progress=False)
    a, b = load_cost(tmp_path / "a.safetensors"), load_cost(tmp_path / "b.safetensors")
    for pa, pb in zip(a.state_dict().values(), b.state_dict().values()):
        # bit-exact for every cost (the relational one once its targets no longer came from MKL's lstsq,
        # whose last bits follow the arrays' memory alignment; a resume that repeats or skips a step differs by ~1e-2)
        torch.testing.assert_close(pa, pb, rtol=0, atol=0)
    assert (tmp_path / "a_loss.png").stat().st_size > 1000


def _train_for_kill(path, stop_after: int | None = None) -> None:
    dyn = LinearDynamics(K)
    cfg = IrlConfig(cost="weighted", iterations=20000, outer_lr=0.05, inner_steps=2, inner_lr=0.05,
                    checkpoint_every=20, threads=1)
    train_irl(dyn, _demos(dyn, n=5), Path(path), cfg, progress=False, stop_after=stop_after)


def test_a_training_killed_with_sigkill_resumes_to_the_same_weights(tmp_path, capsys):
    """Killed early in a long run; resumed to two checkpoints past the kill = the same run uninterrupted."""
    from visirl_testing.processes import sigkill_during

    at = sigkill_during(__file__, "_train_for_kill", tmp_path / "killed.safetensors")
    _train_for_kill(tmp_path / "killed.safetensors", stop_after=at + 40)
    assert f"at step {at}/" in capsys.readouterr().err  # it resumed there (not from scratch)
    _train_for_kill(tmp_path / "whole.safetensors", stop_after=at + 40)
    a, b = load_cost(tmp_path / "whole.safetensors"), load_cost(tmp_path / "killed.safetensors")
    for pa, pb in zip(a.state_dict().values(), b.state_dict().values()):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0)


def _seq(name, steps, k):
    return Sequence(name, np.zeros((steps, k, 3), np.float32), np.zeros((steps, 9)), np.zeros((steps, 8)),
                    np.zeros((steps, 3)), np.zeros((steps, 3)), ["a"] * steps)


def test_bad_demos_and_names_are_clear_errors():
    with pytest.raises(ValueError, match="different numbers of keypoints"):
        make_demo_batch([_seq("a", 5, 3), _seq("b", 5, 4)])
    with pytest.raises(ValueError, match="fewer than 2 steps"):
        make_demo_batch([_seq("a", 1, 3)])
    notes = []
    batch = make_demo_batch([_seq("a", 5, 3), _seq("b", 7, 3)], log=notes.append)
    assert batch.z.shape == (2, 7, 3, 3) and batch.lengths == [5, 7] and "padded" in notes[0]
    with pytest.raises(ValueError, match="unknown cost 'nope'"):
        IrlConfig(cost="nope")
    dyn = LinearDynamics(K)
    with pytest.raises(ValueError, match="K=4"):
        train_irl(dyn, make_demo_batch([_seq("a", 5, 4)]), "/tmp/never.safetensors", IrlConfig(iterations=1),
                  progress=False)


def test_nan_loss_is_skipped_and_psi_kept(tmp_path):
    dyn = LinearDynamics(K)
    demos = _demos(dyn, n=2)
    demos.z[0, 3, 0, 0] = float("nan")
    rec = train_irl(dyn, demos, tmp_path / "n.safetensors", IrlConfig(iterations=5, checkpoint_every=5, threads=1),
                    progress=False)
    assert rec["skipped"] == 5
    torch.testing.assert_close(load_cost(tmp_path / "n.safetensors").phi, torch.ones(K, 2))


def test_relational_targets_do_not_depend_on_memory_alignment_or_threads():
    """The same demonstrations give the same targets bit for bit, however their arrays lie in memory (MKL's
    lstsq did not: the pipeline's serial and parallel runs trained different relational costs)."""
    demo_z = torch.rand(4, 31, K, 3, generator=torch.Generator().manual_seed(3)) * 64
    targets = set()
    for threads in (1, 2):
        torch.set_num_threads(threads)
        for offset in range(8):
            buf = torch.empty(demo_z.numel() + offset)
            z = buf[offset:].view_as(demo_z)
            z.copy_(demo_z)
            cost = make_cost("relational", num_keypoints=K, centres=5)
            cost.init_targets(z, 64)
            targets.add(cost.target.detach().numpy().tobytes())
    torch.set_num_threads(1)
    assert len(targets) == 1
    d = cost.pair_distances(demo_z, 64).mean(0)
    from visirl_planner.costs import rbf_basis
    basis = rbf_basis(d.shape[0], 5, d.dtype)
    torch.testing.assert_close(cost.target.detach(), torch.linalg.lstsq(basis / basis.sum(1, keepdim=True), d).solution,
                               rtol=0, atol=1e-5)  # the least-squares solution still


def test_zero_iterations_write_the_untrained_cost(tmp_path):
    dyn = LinearDynamics(K)
    demos = _demos(dyn, n=3)
    cfg = IrlConfig(cost="keypoint_frame", iterations=0, rbf_centres=3)
    rec = train_irl(dyn, demos, tmp_path / "u.safetensors", cfg, held_out=_demos(dyn, n=2, seed=4), progress=False)
    fresh = make_cost("keypoint_frame", num_keypoints=K, centres=3)
    fresh.prepare(demos.z, demos.q, 64)
    loaded = load_cost(tmp_path / "u.safetensors")
    torch.testing.assert_close(loaded.log_w, fresh.log_w)
    assert int(loaded.cube_k) == int(fresh.cube_k) and rec["final_loss"] == rec["initial_loss"]
    assert rec["val_curve"][0][0] == 0
    with pytest.raises(ValueError, match="iterations >= 0"):
        IrlConfig(iterations=-1)
