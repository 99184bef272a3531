"""Dynamics model: exact rollouts, gradients, training on a toy world, checkpoints, data alignment."""

from dataclasses import asdict
from types import SimpleNamespace

from pathlib import Path

import numpy as np
import yaml
import pytest
import torch

from visirl_dynamics.config import DynamicsConfig, TrainDynamicsConfig
from visirl_dynamics.data import Sequence, make_windows, relative_action, sequences_from_encoded
from visirl_dynamics.model import DynamicsModel
from visirl_dynamics.train import CHECKPOINT_KIND, load_dynamics, open_loop_errors, train_dynamics
from visirl_compute.checkpoint import CheckpointError, save_checkpoint

K = 4


def _model(seed=0, **kw) -> DynamicsModel:
    torch.manual_seed(seed)
    m = DynamicsModel(DynamicsConfig(num_keypoints=K, hidden=16, **kw))
    with torch.no_grad():  # non-trivial statistics, so that the folding is really tested
        m.in_mean.uniform_(-0.5, 0.5)
        m.in_std.uniform_(0.5, 2.0)
        m.out_mean.uniform_(-0.01, 0.01)
        m.out_std.uniform_(0.01, 0.1)
        for w in m.weights:
            w.mul_(3.0)
    return m


def _state(b=3, seed=1):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(b, K, 3, generator=g) * 64, torch.rand(b, 9, generator=g),
            torch.rand(b, 9, generator=g), 0.2 * torch.randn(b, 6, 8, generator=g))


@pytest.mark.parametrize("kw", [{"ensemble": 3, "layers": 2}, {"ensemble": 1, "layers": 1}, {"ensemble": 2, "layers": 3}])
def test_fast_rollout_equals_step_by_step_forward(kw):
    m = _model(**kw)
    z, q, qp, du = _state()
    with torch.no_grad():
        zr, qr = m.rollout(z, q, qp, du)
        a, b, c = z, q, qp
        for t in range(du.shape[1]):
            n1, n2 = m(a, b, c, du[:, t])
            c, a, b = b, n1, n2
            torch.testing.assert_close(zr[:, t + 1], a, atol=2e-3, rtol=1e-4)
            torch.testing.assert_close(qr[:, t + 1], b, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(zr[:, 0], z)


def test_rollout_gradient_matches_finite_differences():
    m = _model().double()
    for p in m.parameters():
        p.requires_grad_(False)
    z, q, qp, du = (t.double() for t in _state(b=1))
    du = du.clone().requires_grad_(True)

    def f(u):
        zz, qq = m.rollout(z, q, qp, u)
        return (zz[..., :2] / 64).pow(2).sum() + qq.pow(2).sum()

    (g,) = torch.autograd.grad(f(du), du)
    eps = 1e-6
    for idx in [(0, 0, 0), (0, 2, 3), (0, 5, 7), (0, 1, 6)]:
        d = torch.zeros_like(du)
        d[idx] = eps
        with torch.no_grad():
            fd = (f(du + d) - f(du - d)) / (2 * eps)
        assert abs(float(fd) - float(g[idx])) <= 1e-5 * max(1.0, abs(float(fd))), idx


def _toy_sequences(n_eps=12, steps=25, seed=0):
    """A toy world: joints follow the relative command; keypoint k is a fixed linear image of the joints."""
    rng = np.random.default_rng(seed)
    a = rng.normal(0, 20, (K, 2, 9))
    seqs = []
    for e in range(n_eps):
        q = np.zeros((steps, 9))
        du = rng.normal(0, 0.1, (steps, 8))
        for t in range(1, steps):
            q[t, :8] = q[t - 1, :8] + du[t - 1]
            q[t, 8] = q[t, 7]
        z = np.concatenate([32 + np.einsum("kdj,tj->tkd", a, q), np.ones((steps, K, 1))], -1)
        u = du + q[:, :8]
        seqs.append(Sequence(f"ep{e}@0", z.astype(np.float32), q, u, np.zeros((steps, 3)), np.zeros((steps, 3)),
                             ["approach"] * steps, seed=e))
    return seqs


@pytest.mark.slow
def test_trained_tiny_model_beats_no_change_and_resumes_exactly(tmp_path):
    seqs = _toy_sequences()
    mcfg = DynamicsConfig(num_keypoints=K, hidden=32, ensemble=2)
    tcfg = TrainDynamicsConfig(iterations=800, batch_size=64, lr=3e-3, rollout_steps=3, checkpoint_every=200, threads=1)
    rec = train_dynamics(seqs, tmp_path / "a.safetensors", mcfg, tcfg, progress=False)
    err = rec["val_errors"]
    assert err["keypoints_px"][0] < 0.5 * err["no_change_keypoints_px"][0]
    assert err["keypoints_px"][-1] < 0.5 * err["no_change_keypoints_px"][-1]
    assert err["joints_rad"][-1] < 0.5 * err["no_change_joints_rad"][-1]
    assert (tmp_path / "a_loss.png").stat().st_size > 1000
    # Interrupted at 200 steps and resumed: the same weights as the uninterrupted run.
    train_dynamics(seqs, tmp_path / "b.safetensors", mcfg, tcfg, progress=False, stop_after=200)
    train_dynamics(seqs, tmp_path / "b.safetensors", mcfg, tcfg, progress=False)
    a, b = load_dynamics(tmp_path / "a.safetensors"), load_dynamics(tmp_path / "b.safetensors")
    for pa, pb in zip(a.state_dict().values(), b.state_dict().values()):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0)


KILL_CFG = dict(iterations=5000, batch_size=64, lr=3e-3, rollout_steps=3, checkpoint_every=50, threads=1)


def _train_for_kill(path, stop_after: int | None = None) -> None:
    train_dynamics(_toy_sequences(), Path(path), DynamicsConfig(num_keypoints=K, hidden=32, ensemble=2),
                   TrainDynamicsConfig(**KILL_CFG), progress=False, stop_after=stop_after)


@pytest.mark.slow
def test_a_training_killed_with_sigkill_resumes_to_the_same_weights(tmp_path, capsys):
    """Killed early in a long run; resumed to two checkpoints past the kill = the same run uninterrupted."""
    from visirl_testing.processes import sigkill_during

    at = sigkill_during(__file__, "_train_for_kill", tmp_path / "killed.safetensors")  # a whole checkpoint
    _train_for_kill(tmp_path / "killed.safetensors", stop_after=at + 100)  # resumes from it
    assert f"at step {at}/" in capsys.readouterr().err  # it resumed there (not from scratch)
    _train_for_kill(tmp_path / "whole.safetensors", stop_after=at + 100)
    a, b = load_dynamics(tmp_path / "whole.safetensors"), load_dynamics(tmp_path / "killed.safetensors")
    for pa, pb in zip(a.state_dict().values(), b.state_dict().values()):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0)


def test_checkpoint_round_trip_and_errors(tmp_path):
    m = _model()
    path = tmp_path / "d.safetensors"
    save_checkpoint(path, CHECKPOINT_KIND, m, {"model": asdict(m.cfg), "train": {}}, 7)
    loaded = load_dynamics(path)
    z, q, qp, du = _state()
    with torch.no_grad():
        torch.testing.assert_close(loaded.rollout(z, q, qp, du)[0], m.rollout(z, q, qp, du)[0], rtol=0, atol=0)
    with pytest.raises(CheckpointError, match="nope.safetensors"):
        load_dynamics(tmp_path / "nope.safetensors")
    (tmp_path / "bad.safetensors").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="bad.safetensors"):
        load_dynamics(tmp_path / "bad.safetensors")


def test_sequences_cut_30hz_episodes_into_5hz_phases_with_end_of_interval_actions():
    n = 20
    arrays = {"z": np.arange(n * K * 3, dtype=np.float32).reshape(n, K, 3), "q": np.arange(n * 9.0).reshape(n, 9),
              "u": np.arange(n * 8.0).reshape(n, 8) + 0.5, "gripper": np.zeros((n, 3)),
              "small_cube": np.zeros((n, 3)), "phase": np.array(["a"] * n), "step": np.arange(n),
              "seed": np.array([4]), "length": np.array([n]), "name": np.array(["ep"])}
    seqs = sequences_from_encoded(arrays, phases=(0, 1, 5))
    assert [s.name for s in seqs] == ["ep@0", "ep@1", "ep@5"]
    s1 = seqs[1]
    np.testing.assert_array_equal(s1.q, arrays["q"][[1, 7, 13, 19]])
    np.testing.assert_array_equal(s1.u[:3], arrays["u"][[6, 12, 18]])  # command in force at the interval's end
    np.testing.assert_array_equal(s1.u[3], arrays["u"][19])  # the last one repeats
    w = make_windows(seqs[:1], 2)
    assert w.z.shape == (2, 3, K, 3) and w.q.shape == (2, 4, 9) and w.du.shape == (2, 2, 8)
    np.testing.assert_array_equal(w.q[0, 0], w.q[0, 1])  # q_prev at the first step is q_0
    np.testing.assert_allclose(w.du[0, 0], relative_action(seqs[0].u[0], seqs[0].q[0]))


def test_held_joint_offsets_are_cut_only_where_each_step_sees_one_offset(tmp_path):
    from visirl_dynamics.data import held_phases

    def folder(name, expert):
        d = tmp_path / name
        d.mkdir()
        (d / "episodes.yaml").write_text(yaml.safe_dump({"kind": name, "expert": expert, "episodes": []}))
        return d

    assert held_phases(folder("demos", None)) == (0, 1, 2, 3, 4, 5)  # smooth commands: every cut
    assert held_phases(folder("explore", {"joint_offset_std": 0.15, "seed": 1})) == (0,)  # held 6 steps from step 0
    assert held_phases(folder("explore12", {"joint_offset_std": 0.15, "joint_offset_hold": 12})) == (0,)
    assert held_phases(folder("noise", {"joint_noise_std": 0.01})) == (0, 1, 2, 3, 4, 5)  # no held offsets
    assert held_phases(folder("odd", {"joint_offset_std": 0.1, "joint_offset_hold": 4})) == (0, 1, 2, 3, 4, 5)


def test_open_loop_errors_of_a_perfect_copy_are_zero_for_no_change_world():
    m = _model()
    with torch.no_grad():
        m.weights[-1].zero_()
        m.biases[-1].zero_()
        m.out_mean.zero_()
    seq = _toy_sequences(1)[0]
    seq.q[:] = 0
    seq.u[:] = 0  # commands that hold the joints where they are
    seq.z[:] = seq.z[:1]
    err = open_loop_errors(m, make_windows([seq], 4))
    assert max(err["keypoints_px"]) < 1e-4 and max(err["joints_rad"]) < 1e-6


@pytest.mark.parametrize("kw", [{"ensemble": 3, "layers": 2}, {"ensemble": 1, "layers": 1, "joint_prior": False}])
def test_hand_written_reverse_mode_equals_autograd(kw):
    m = _model(**kw)
    for p in m.parameters():
        p.requires_grad_(False)
    z, q, qp, du = _state()
    g = torch.Generator().manual_seed(5)
    gz, gq = torch.randn(3, 7, K, 3, generator=g), torch.randn(3, 7, 9, generator=g)
    d = du.clone().requires_grad_(True)
    zz, qq = m.rollout(z, q, qp, d)
    (ref,) = torch.autograd.grad((zz * gz).sum() + (qq * gq).sum(), d)
    z2, q2, cache = m.rollout_cached(z, q, qp, du)
    torch.testing.assert_close(z2, zz.detach())
    torch.testing.assert_close(m.rollout_vjp(cache, gz, gq), ref, rtol=1e-4, atol=1e-4)


class _ArmDetector:
    """A keypoint detector that is a known function of the image: centroids (px) of the Panda's grey pixels
    (r = g = b, not the white sky; the table is (128, 128, 121)): the light links, the dark hand, and the
    light links weighted towards the top and towards the bottom of the image. So each joint's response is real
    and different, where a random KeypointDetector's soft-argmax barely moves (~0.01 px)."""

    cfg = SimpleNamespace(image_size=64, views=1)
    cameras: dict = {}

    def __call__(self, images: torch.Tensor) -> torch.Tensor:
        r, g, b = images.unbind(1)
        grey = ((r - b).abs() < 0.02) & ((r - g).abs() < 0.02) & (r < 0.99)
        light, dark = (grey & (r > 0.5)).float(), (grey & (r <= 0.5)).float()
        h, w = images.shape[-2:]
        ys, xs = torch.meshgrid(torch.arange(h) + 0.5, torch.arange(w) + 0.5, indexing="ij")
        masks = torch.stack([light, dark, light * (1 - ys / h), light * ys / h], 1)
        n = masks.sum((-2, -1)).clamp_min(1e-6)
        return torch.stack([(masks * xs).sum((-2, -1)) / n, (masks * ys).sum((-2, -1)) / n, (n > 1).float()], -1)


class _LinearModel:
    """A dynamics "model" whose keypoint response is known: z' = z + du[:7] @ A / delta (A: (7, K, 2) px)."""

    def __init__(self, response: np.ndarray, delta: float):
        self.a = torch.as_tensor(response, dtype=torch.float32).reshape(7, -1) / delta

    def rollout(self, z0, q0, q_prev0, du):
        zs = [z0]
        for t in range(du.shape[1]):
            dxy = (du[:, t, :7] @ self.a).reshape(z0.shape[0], -1, 2)
            zs.append(zs[-1] + torch.cat([dxy, torch.zeros_like(dxy[..., :1])], -1))
        return torch.stack(zs, 1), None


def _sim_response(det, seed: int, delta: float):
    """The simulator's keypoint response, computed here on its own (a fresh episode per joint, no saved
    states): from the settled home pose (12 steps holding the command), one 5 Hz step (6 sim steps at 30 Hz)
    commanding the measured joints with arm joint j `delta` rad further. -> z0 (K, 3), q0 (9,), (7, K, 2) px."""
    from visirl_perception.keypoint_net import images_to_tensor
    from visirl_perception.train import sim_config_for
    from visirl_sim.panda_env import PandaPickPlaceEnv

    response = []
    for j in [None] + list(range(7)):  # None: the command unchanged, what each joint's step is compared with
        with PandaPickPlaceEnv(sim_config_for(det)) as env:
            obs = env.reset(seed)
            for _ in range(12):
                obs, _ = env.step(env.last_command)
            z0, q0 = det(images_to_tensor(obs.rgb))[0].numpy(), obs.joint_position.copy()
            cmd = q0[:8].copy()  # 7 arm joints + the finger
            if j is not None:
                cmd[j] += delta
            for _ in range(6):
                obs, _ = env.step(cmd)
            response.append(det(images_to_tensor(obs.rgb))[0].numpy()[:, :2])
    return z0, q0, np.array(response[1:]) - response[0]


def _cosine(a, b) -> float:
    return float((a * b).sum() / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-9))


def test_action_response_compares_sim_and_model_per_joint():
    from visirl_dynamics.bench import action_response

    det, seed, delta = _ArmDetector(), 9003, 0.1
    z0, q0, real = _sim_response(det, seed, delta)
    real_px = np.linalg.norm(real, axis=-1).sum(-1)  # (7,) sum of |dz| over the keypoints
    assert np.all(real_px > 0.5), real_px  # every arm joint moves the arm in view
    flat = real.reshape(7, -1)
    between = np.array([[_cosine(a, b) for b in flat] for a in flat])[~np.eye(7, dtype=bool)]
    assert np.all(np.abs(between) < 0.98), between  # distinct responses: comparing the wrong joints shows

    # A model with exactly the simulator's response: the same magnitudes and cosine 1 for every joint; the
    # negated model: cosine -1.
    for sign in (1, -1):
        r = action_response(_LinearModel(sign * real, delta), det, seeds=(seed,), poses=(0,), delta=delta)
        assert [x["joint"] for x in r["joints"]] == list(range(1, 8))
        for x, px in zip(r["joints"], real_px):
            assert x["sim_px"] == pytest.approx(px, abs=0.02), x
            assert x["model_px"] == pytest.approx(px, abs=0.02), x
            assert x["cosine"] == pytest.approx(sign, abs=0.01), x
            assert x["gain"] == pytest.approx(sign, abs=0.01), x

    # A real DynamicsModel: its response is the change of its one-step prediction that the joint step makes
    # (against the prediction without it, not against z0: the model also predicts a drift).
    model = _model()
    t = lambda a: torch.as_tensor(a, dtype=torch.float32)[None]  # noqa: E731
    r = action_response(model, det, seeds=(seed,), poses=(0,), delta=delta)
    with torch.no_grad():
        base = model.rollout(t(z0), t(q0), t(q0), torch.zeros(1, 1, 8))[0][0, 1, :, :2].numpy()
        for j, x in enumerate(r["joints"]):
            du = torch.zeros(1, 1, 8)
            du[0, 0, j] = delta
            pred = model.rollout(t(z0), t(q0), t(q0), du)[0][0, 1, :, :2].numpy() - base
            assert pred.any()
            assert x["model_px"] == pytest.approx(np.linalg.norm(pred, axis=-1).sum(), abs=0.02), x
            assert x["cosine"] == pytest.approx(_cosine(real[j], pred), abs=0.01), x


def _cartesian_model(seed=0) -> DynamicsModel:
    return _model(seed, state="points", actions="cartesian", ensemble=2)


def test_a_model_of_3d_points_under_end_effector_actions_rolls_out_and_differentiates():
    """state "points" (m, no image scaling) with the 5-value end-effector action: no joint prior, the fast
    rollout is the step-by-step forward, the hand-written reverse mode equals autograd."""
    m = _cartesian_model()
    assert m.action_dim == 5 and not m.uses_prior and m.error_unit == "cm"
    for p in m.parameters():
        p.requires_grad_(False)
    g = torch.Generator().manual_seed(3)
    z, q, qp = torch.rand(3, K, 3, generator=g), torch.rand(3, 9, generator=g), torch.rand(3, 9, generator=g)
    a = torch.rand(3, 6, 5, generator=g) * 2 - 1
    with torch.no_grad():
        zr, qr = m.rollout(z, q, qp, a)
        n1, n2 = m(z, q, qp, a[:, 0])
    torch.testing.assert_close(zr[:, 1], n1, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(qr[:, 1], n2, atol=1e-4, rtol=1e-4)
    gz, gq = torch.randn(3, 7, K, 3, generator=g), torch.randn(3, 7, 9, generator=g)
    d = a.clone().requires_grad_(True)
    zz, qq = m.rollout(z, q, qp, d)
    (ref,) = torch.autograd.grad((zz * gz).sum() + (qq * gq).sum(), d)
    _, _, cache = m.rollout_cached(z, q, qp, a)
    torch.testing.assert_close(m.rollout_vjp(cache, gz, gq), ref, rtol=1e-4, atol=1e-4)


def test_windows_take_the_lifted_points_and_the_demonstrators_end_effector_actions():
    from visirl_description.actions import ActionSpace
    from visirl_dynamics.data import model_inputs

    rng = np.random.default_rng(0)
    q = np.tile(np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8, 0.04, 0.04]), (6, 1)) + 0.02 * rng.standard_normal((6, 9))
    u = q[:, :8] + 0.05 * rng.standard_normal((6, 8))
    seq = Sequence("ep@0", np.zeros((6, K, 3), np.float32), q, u, np.zeros((6, 3)), np.zeros((6, 3)),
                   points=rng.standard_normal((6, K, 3)).astype(np.float32))
    w = make_windows([seq], 2, state="points", actions="cartesian")
    assert w.du.shape == (4, 2, 5)
    np.testing.assert_allclose(w.du[0], ActionSpace().demo_actions(q, u)[:2], atol=1e-6)
    np.testing.assert_array_equal(w.z[1], seq.points[1:4])
    with pytest.raises(ValueError, match="render_depth"):
        model_inputs(Sequence("x@0", seq.z, q, u, seq.gripper, seq.small_cube), state="points")


class _LinearCartesianModel:
    """z' = z + a @ B: a known 3D response (cm per unit action) to each end-effector action dimension."""

    def __init__(self, response_cm: np.ndarray, delta: float):
        self.b = torch.as_tensor(response_cm, dtype=torch.float32).reshape(5, -1) / (100.0 * delta)

    def rollout(self, z0, q0, q_prev0, a):
        zs = [z0]
        for t in range(a.shape[1]):
            zs.append(zs[-1] + (a[:, t] @ self.b).reshape(z0.shape))
        return torch.stack(zs, 1), None


def test_cartesian_response_compares_sim_and_model_per_action_dimension():
    """The simulator's response to each end-effector action dimension, computed here on its own (a fresh
    episode each, the action executed through the IK with the command ramped over the 0.2 s step, the keypoints
    lifted with the depth image): a model with exactly that response has gain and cosine 1, its negation -1."""
    from visirl_description.actions import ActionSpace
    from visirl_description.panda import FINGER_OPEN
    from visirl_dynamics.bench import CARTESIAN_DIMENSIONS, cartesian_response
    from visirl_perception.keypoint_net import images_to_tensor
    from visirl_perception.keypoints_3d import lift_keypoints
    from visirl_perception.train import sim_config_for
    from visirl_sim.panda_env import PandaPickPlaceEnv

    det, seed, delta = _ArmDetector(), 9003, 0.25
    sim = sim_config_for(det, render_depth=True)
    camera, space = sim.scene_camera().pinhole(64), ActionSpace()
    points = []
    for j in [None] + list(range(5)):
        with PandaPickPlaceEnv(sim) as env:
            obs = env.reset(seed)
            for _ in range(12):
                obs, _ = env.step(env.last_command)
            q0, c_prev = obs.joint_position.copy(), obs.last_command.copy()
            a = np.array([0.0, 0.0, 0.0, 0.0, c_prev[7] / FINGER_OPEN * 2 - 1])
            if j is not None:
                a[j] += delta if a[j] + delta <= 1 else -delta
            cmd = space.command(a, q0)
            for k in range(6):
                obs, _ = env.step(c_prev + (k + 1) / 6 * (cmd - c_prev))
            points.append(lift_keypoints(det(images_to_tensor(obs.rgb))[0].numpy(), obs.depth, camera))
    sign = np.array([1, 1, 1, 1, -1.0])  # the fingers start open: their step is a step closed
    real = 100.0 * (np.array(points[1:]) - points[0]) * sign[:, None, None]  # (5, K, 3) cm
    moved = np.linalg.norm(real, axis=-1).sum(-1)
    assert np.all(moved[:3] > 0.5), moved  # a 2 cm step of the hand moves its keypoints
    for s in (1, -1):
        r = cartesian_response(_LinearCartesianModel(s * real, delta), det, seeds=(seed,), poses=(0,), delta=delta)
        assert [x["dimension"] for x in r["dimensions"]] == list(CARTESIAN_DIMENSIONS)
        for x, cm in zip(r["dimensions"], moved):
            assert x["sim"] == pytest.approx(cm, abs=0.02), x
            assert x["model"] == pytest.approx(cm, abs=0.02), x
            if cm > 0.05:
                assert x["gain"] == pytest.approx(s, abs=0.02) and x["cosine"] == pytest.approx(s, abs=0.02), x
