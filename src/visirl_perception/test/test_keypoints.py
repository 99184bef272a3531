"""The keypoint autoencoder: shapes and ranges, gradients, learning on moving squares, checkpoints."""

from pathlib import Path

import numpy as np
import pytest
import torch

from visirl_perception.keypoint_net import KeypointConfig, KeypointDetector, Transporter, images_to_tensor
from visirl_perception.train import PairSampler, TrainKeypointsConfig, load_detector, train_keypoints
from visirl_compute.checkpoint import CheckpointError

SMALL = KeypointConfig(num_keypoints=4, image_size=32, channels=16, feature_channels=16, gaussian_std=0.15)
FINE = KeypointConfig(num_keypoints=4, image_size=32, channels=16, feature_channels=16, gaussian_std=0.15,
                      heatmap_stride=2)  # heatmaps and transported features at half the image size


def squares(n_episodes=6, length=12, size=32, seed=0):
    """Episodes of two coloured squares (red moving, blue still per episode) on grey: (T, H, W, 3) uint8."""
    rng = np.random.default_rng(seed)
    episodes, centres = [], []
    for _ in range(n_episodes):
        blue = rng.integers(6, size - 6, 2)
        start, end = rng.integers(6, size - 6, 2), rng.integers(6, size - 6, 2)
        frames, cs = [], []
        for t in np.linspace(0, 1, length):
            red = np.round(start + t * (end - start)).astype(int)
            img = np.full((size, size, 3), 90, np.uint8)
            img[red[1] - 3:red[1] + 3, red[0] - 3:red[0] + 3] = (230, 30, 30)
            img[blue[1] - 3:blue[1] + 3, blue[0] - 3:blue[0] + 3] = (30, 30, 230)
            frames.append(img)
            cs.append([red, blue])
        episodes.append(np.stack(frames))
        centres.append(np.array(cs, dtype=np.float32))
    return episodes, centres


@pytest.mark.parametrize("cfg", [SMALL, FINE], ids=["stride4", "stride2"])
def test_shapes_and_ranges(cfg):
    det = KeypointDetector(cfg).eval()
    imgs = images_to_tensor(np.random.default_rng(0).integers(0, 255, (5, 32, 32, 3), dtype=np.uint8))
    kp = det(imgs)
    assert kp.shape == (5, 4, 3)
    assert det.heatmaps(imgs).shape == (5, 4, 32 // cfg.heatmap_stride, 32 // cfg.heatmap_stride)
    assert torch.all((kp[..., :2] >= 0) & (kp[..., :2] <= 32))
    assert torch.all((kp[..., 2] >= 0) & (kp[..., 2] <= 1))
    recon, _ = Transporter(cfg)(imgs, imgs.flip(0))
    assert recon.shape == imgs.shape
    with pytest.raises(ValueError):
        KeypointConfig(image_size=30)
    with pytest.raises(ValueError):
        KeypointConfig(heatmap_stride=3)


def test_detector_is_a_pure_function_of_one_image():
    det = KeypointDetector(SMALL).eval()
    imgs = images_to_tensor(np.random.default_rng(1).integers(0, 255, (3, 32, 32, 3), dtype=np.uint8))
    with torch.no_grad():
        batch = det(imgs)
        single = torch.cat([det(imgs[i:i + 1]) for i in range(3)])
    torch.testing.assert_close(batch, single)


@pytest.mark.parametrize("cfg", [SMALL, FINE], ids=["stride4", "stride2"])
def test_gradients_reach_every_parameter(cfg):
    model = Transporter(cfg)
    episodes, _ = squares(2)
    src, tgt = images_to_tensor(episodes[0][:4]), images_to_tensor(episodes[1][:4])
    loss, _ = model.loss(src, tgt)
    loss.backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not torch.any(p.grad != 0)]
    assert not missing, missing


@pytest.mark.slow
@pytest.mark.parametrize("model_cfg", [SMALL, FINE], ids=["stride4", "stride2"])
def test_training_on_squares_lowers_the_loss_and_finds_the_squares(tmp_path, model_cfg):
    episodes, centres = squares(8, seed=3)
    cfg = TrainKeypointsConfig(iterations=300, batch_size=16, lr=2e-3, checkpoint_every=150, frame_rate_hz=10,
                               val_fraction=0.25, threads=1, seed=0)
    record = train_keypoints(episodes, tmp_path / "kp.safetensors", model_cfg, cfg, progress=False)
    curve = np.array(record["curve"])
    assert curve[-5:, 1].mean() < 0.5 * curve[:5, 1].mean()
    det = load_detector(tmp_path / "kp.safetensors")
    frames = np.concatenate(episodes[-2:])
    truth = np.concatenate(centres[-2:])  # (N, 2 squares, 2)
    with torch.no_grad():
        kp = det(images_to_tensor(frames)).numpy()
    # For each square, the best keypoint tracks it within 3 px on held-out episodes.
    for s in range(2):
        err = np.linalg.norm(kp[:, :, None, :2] - truth[:, None, s:s + 1], axis=-1)[..., 0]  # (N, K)
        assert err.mean(axis=0).min() < 3.0, (s, err.mean(axis=0))
    for suffix in ("_loss.png", "_keypoints.png", ".json"):
        assert (tmp_path / f"kp{suffix}").stat().st_size > 0


def test_resume_gives_the_same_weights(tmp_path):
    episodes, _ = squares(4, seed=5)
    cfg = TrainKeypointsConfig(iterations=20, batch_size=4, checkpoint_every=10, val_fraction=0.25, threads=1)
    train_keypoints(episodes, tmp_path / "full.safetensors", SMALL, cfg, progress=False)
    train_keypoints(episodes, tmp_path / "resumed.safetensors", SMALL, cfg, progress=False, stop_after=13)
    train_keypoints(episodes, tmp_path / "resumed.safetensors", SMALL, cfg, progress=False)  # resumes at 13
    a, b = load_detector(tmp_path / "full.safetensors"), load_detector(tmp_path / "resumed.safetensors")
    for (na, pa), (nb, pb) in zip(a.state_dict().items(), b.state_dict().items()):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0, msg=na)


def _train_for_kill(path, stop_after: int | None = None) -> None:
    episodes, _ = squares(4, seed=5)
    cfg = TrainKeypointsConfig(iterations=1000, batch_size=4, checkpoint_every=10, val_fraction=0.25, threads=1)
    train_keypoints(episodes, Path(path), SMALL, cfg, progress=False, stop_after=stop_after)


def test_a_training_killed_with_sigkill_resumes_to_the_same_weights(tmp_path, capsys):
    """Killed early in a long run; resumed to two checkpoints past the kill = the same run uninterrupted."""
    from visirl_testing.processes import sigkill_during

    at = sigkill_during(__file__, "_train_for_kill", tmp_path / "killed.safetensors")
    _train_for_kill(tmp_path / "killed.safetensors", stop_after=at + 20)
    assert f"at step {at}/" in capsys.readouterr().err  # it resumed there (not from scratch)
    _train_for_kill(tmp_path / "whole.safetensors", stop_after=at + 20)
    a, b = load_detector(tmp_path / "whole.safetensors"), load_detector(tmp_path / "killed.safetensors")
    for (na, pa), (nb, pb) in zip(a.state_dict().items(), b.state_dict().items()):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0, msg=na)


def test_checkpoint_round_trip_is_exact(tmp_path):
    from visirl_compute.checkpoint import load_checkpoint, restore, save_checkpoint

    model = Transporter(SMALL)
    opt = torch.optim.Adam(model.parameters())
    model.loss(images_to_tensor(squares(1)[0][0][:2]), images_to_tensor(squares(1)[0][0][2:4]))[0].backward()
    opt.step()
    save_checkpoint(tmp_path / "c.safetensors", "keypoints", model, {"x": 1}, 7, opt)
    other = Transporter(SMALL)
    other_opt = torch.optim.Adam(other.parameters())
    tensors, meta = load_checkpoint(tmp_path / "c.safetensors", "keypoints")
    assert restore(tensors, meta, other, other_opt) == 7
    for (k, a), b in zip(model.state_dict().items(), other.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=k)
    sa, sb = opt.state_dict()["state"], other_opt.state_dict()["state"]
    for i in sa:
        torch.testing.assert_close(sa[i]["exp_avg"], sb[i]["exp_avg"], rtol=0, atol=0)


def test_missing_and_corrupt_checkpoints_name_the_file(tmp_path):
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_detector(tmp_path / "nope.safetensors")
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x00garbage" * 10)
    with pytest.raises(CheckpointError, match=str(bad)):
        load_detector(bad)


def test_pair_sampler_is_deterministic():
    episodes, _ = squares(3)
    s = PairSampler(episodes, 0.5, seed=1)
    a, b = s.batch(5, 8), s.batch(5, 8)
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.array_equal(s.batch(6, 8)[0], a[0])


def test_foreground_weighting_counts_object_pixels_more():
    model = Transporter(SMALL)
    episodes, _ = squares(2)
    src, tgt = images_to_tensor(episodes[0][:4]), images_to_tensor(episodes[1][:4])
    background = torch.full((3, 32, 32), 90 / 255.0)
    plain, info = model.loss(src, tgt)
    weighted, winfo = model.loss(src, tgt, background, foreground_weight=20.0)
    assert winfo["loss_recon"] == pytest.approx(info["loss_recon"], rel=1e-5)
    assert weighted.item() != pytest.approx(plain.item(), rel=1e-3)  # the squares now weigh more
    with pytest.raises(ValueError):
        TrainKeypointsConfig(foreground_weight=-1)


TWO = KeypointConfig(num_keypoints=6, image_size=32, channels=16, feature_channels=16, gaussian_std=0.15, views=2)


def test_two_views_give_each_view_its_own_keypoints_in_side_by_side_pixels():
    det = KeypointDetector(TWO).eval()
    imgs = images_to_tensor(np.random.default_rng(2).integers(0, 255, (3, 32, 64, 3), dtype=np.uint8))
    with torch.no_grad():
        kp = det(imgs)
        left, right = det.per_view(imgs[..., :32]), det.per_view(imgs[..., 32:])
    assert kp.shape == (3, 6, 3)
    # The first K/2 keypoints are the left view's, the rest the right view's, offset by one view width.
    assert torch.all((kp[:, :3, 0] >= 0) & (kp[:, :3, 0] <= 32)) and torch.all((kp[:, 3:, 0] >= 32) & (kp[:, 3:, 0] <= 64))
    torch.testing.assert_close(kp[:, :3], left)
    torch.testing.assert_close(kp[:, 3:], right + torch.tensor([32.0, 0.0, 0.0]))
    assert torch.all((kp[..., 1] >= 0) & (kp[..., 1] <= 32)) and torch.all((kp[..., 2] >= 0) & (kp[..., 2] <= 1))
    for bad in ({"views": 3}, {"views": 2, "num_keypoints": 5}):
        with pytest.raises(ValueError):
            KeypointConfig(**bad)


@pytest.mark.slow
def test_two_view_training_reconstructs_both_views_and_finds_the_squares(tmp_path):
    """Side-by-side episodes (the same squares, the right view mirrored): gradients reach every parameter,
    the reconstruction is side by side, and each view's square is tracked by a keypoint of that view."""
    episodes, centres = squares(8, seed=3)
    two = [np.concatenate([e, e[:, :, ::-1]], axis=2) for e in episodes]
    model = Transporter(TWO)
    loss, _ = model.loss(images_to_tensor(two[0][:4]), images_to_tensor(two[1][:4]))
    loss.backward()
    assert not [n for n, p in model.named_parameters() if p.grad is None or not torch.any(p.grad != 0)]
    assert model(images_to_tensor(two[0][:2]), images_to_tensor(two[0][2:4]))[0].shape == (2, 3, 32, 64)
    cfg = TrainKeypointsConfig(iterations=300, batch_size=8, lr=2e-3, checkpoint_every=150, val_fraction=0.25,
                               threads=1, seed=0)
    train_keypoints(two, tmp_path / "kp.safetensors", TWO, cfg, progress=False)
    det = load_detector(tmp_path / "kp.safetensors")
    assert det.cfg.views == 2
    with torch.no_grad():
        kp = det(images_to_tensor(np.concatenate(two[-2:]))).numpy()
    red = np.concatenate(centres[-2:])[:, 0]  # (N, 2) in the left view
    mirrored = np.stack([64 - 1 - red[:, 0], red[:, 1]], axis=1)  # the same square in the right view
    for view, truth in ((0, red), (1, mirrored)):
        err = np.linalg.norm(kp[:, 3 * view:3 * view + 3, :2] - truth[:, None], axis=-1).mean(axis=0)
        assert err.min() < 3.0, (view, err)
    with pytest.raises(ValueError, match="64x32"):
        train_keypoints(episodes, tmp_path / "other.safetensors", TWO, cfg, progress=False)
