"""Unsupervised keypoints: a Transporter-style autoencoder with a keypoint bottleneck (torch, no rclpy).

KeypointDetector (the part that runs on the robot): image -> K heatmaps (a quarter of the view's size, or
half with KeypointConfig.heatmap_stride 2) -> spatial softmax -> soft-argmax
(x, y) in pixels + an intensity in [0, 1] (the heatmap's expected sigmoid activation under its own softmax:
near 1 for a sharp confident peak, near 0 for a flat map, i.e. "the keypoint exists").
Transporter (training only, Kulkarni et al. 2019): features of a source frame are transported to where the
target frame's keypoints are (Gaussian maps), and a decoder reconstructs the target frame from them.
Shapes: images (B, 3, H, W) float in [0, 1]; keypoints (B, K, 3) = (x px, y px, intensity).
Several views (`KeypointConfig.views`, W = views x H, side by side): the same network runs on each view as a
square image and gives it K / views keypoints; keypoints of view v come after those of view v - 1 and their x
includes the view's offset v x H, so they are pixel positions in the side-by-side image.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from visirl_perception.config import KeypointConfig


def _conv(cin: int, cout: int, k: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, k // 2), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


def _encoder(cfg: KeypointConfig, out_channels: int) -> nn.Sequential:
    c = cfg.channels
    return nn.Sequential(_conv(3, c, 5, 2), _conv(c, c, 3), _conv(c, 2 * c, 3, cfg.heatmap_stride // 2),
                         _conv(2 * c, 2 * c, 3), nn.Conv2d(2 * c, out_channels, 1))


def split_views(images: torch.Tensor, views: int) -> torch.Tensor:
    """(B, C, H, V*H) side-by-side views -> (V*B, C, H, H), view-major."""
    return images if views == 1 else torch.cat(images.chunk(views, dim=3), dim=0)


def join_views(images: torch.Tensor, views: int) -> torch.Tensor:
    """Inverse of split_views: (V*B, C, H, H) -> (B, C, H, V*H)."""
    return images if views == 1 else torch.cat(images.chunk(views, dim=0), dim=3)


class KeypointDetector(nn.Module):
    """image (B, 3, H, W) in [0, 1] -> keypoints (B, K, 3): x, y in pixels, intensity in [0, 1]."""

    def __init__(self, cfg: KeypointConfig):
        super().__init__()
        self.cfg = cfg
        # The camera_* SimConfig fields of the frames it was trained on, if not the defaults (set from the
        # checkpoint by load_detector; visirl_perception.train.sim_config_for renders with them).
        self.cameras: dict = {}
        self.net = _encoder(cfg, cfg.keypoints_per_view)
        n = cfg.map_size
        # Pixel centres of the heatmap cells, in image pixels.
        centres = (torch.arange(n, dtype=torch.float32) + 0.5) * (cfg.image_size / n)
        self.register_buffer("grid", centres, persistent=False)

    def heatmaps(self, images: torch.Tensor) -> torch.Tensor:
        """Raw heatmap logits (B, K, n, n)."""
        return self.net(images)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        v = self.cfg.views
        if v == 1:
            return self.keypoints_from_heatmaps(self.heatmaps(images))
        return self.join_keypoints(self.per_view(split_views(images, v)))

    def per_view(self, views: torch.Tensor) -> torch.Tensor:
        """Square single-view images (N, 3, H, H) -> (N, K / views, 3) keypoints in each view's own pixels."""
        return self.keypoints_from_heatmaps(self.heatmaps(views))

    def join_keypoints(self, kp: torch.Tensor) -> torch.Tensor:
        """(V*B, K / V, 3) view-major per-view keypoints -> (B, K, 3) in side-by-side image pixels."""
        v = self.cfg.views
        if v == 1:
            return kp
        return torch.cat([c + c.new_tensor([i * self.cfg.image_size, 0.0, 0.0])
                          for i, c in enumerate(kp.chunk(v, dim=0))], dim=1)

    def keypoints_from_heatmaps(self, logits: torch.Tensor) -> torch.Tensor:
        b, k, n, _ = logits.shape
        flat = logits.reshape(b, k, n * n)
        prob = F.softmax(flat, dim=-1).reshape(b, k, n, n)
        x = (prob.sum(dim=2) * self.grid).sum(dim=-1)  # marginal over rows -> columns
        y = (prob.sum(dim=3) * self.grid).sum(dim=-1)
        intensity = (prob * torch.sigmoid(logits)).sum(dim=(2, 3))
        return torch.stack([x, y, intensity], dim=-1)


class Transporter(nn.Module):
    """The training autoencoder: reconstruct a target frame from a source frame and both frames' keypoints."""

    def __init__(self, cfg: KeypointConfig):
        super().__init__()
        self.cfg = cfg
        self.detector = KeypointDetector(cfg)
        self.features = _encoder(cfg, cfg.feature_channels)
        c = cfg.channels
        # One 2x upsampling per halving of the encoders (two at heatmap_stride 4, one at 2).
        def up() -> list[nn.Module]:
            return [nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False)]

        self.decoder = nn.Sequential(
            _conv(cfg.feature_channels, 2 * c, 3), *(up() if cfg.heatmap_stride == 4 else []),
            _conv(2 * c, c, 3), *up(), _conv(c, c, 3), nn.Conv2d(c, 3, 3, padding=1),
        )

    def gaussian_maps(self, keypoints: torch.Tensor) -> torch.Tensor:
        """(B, K, 3) keypoints -> (B, K, n, n) Gaussian maps (peak 1) at their positions."""
        cfg = self.cfg
        n = cfg.map_size
        coords = (torch.arange(n, dtype=keypoints.dtype, device=keypoints.device) + 0.5) / n * 2 - 1
        kx = keypoints[..., 0] / cfg.image_size * 2 - 1
        ky = keypoints[..., 1] / cfg.image_size * 2 - 1
        gx = torch.exp(-((coords[None, None, :] - kx[..., None]) ** 2) / (2 * cfg.gaussian_std**2))
        gy = torch.exp(-((coords[None, None, :] - ky[..., None]) ** 2) / (2 * cfg.gaussian_std**2))
        return gy[..., :, None] * gx[..., None, :]

    def forward(self, source: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, dict]:
        """Reconstruction of `target` (B, 3, H, W) and intermediate tensors (keypoints, maps). With several
        views each view is transported and reconstructed on its own (as V x B square frames)."""
        v = self.cfg.views
        source, target = split_views(source, v), split_views(target, v)
        both = torch.cat([source, target], dim=0)
        kp = self.detector.per_view(both)
        feats = self.features(both)
        b = source.shape[0]
        kp_s, kp_t = kp[:b], kp[b:]
        g_s, g_t = self.gaussian_maps(kp_s), self.gaussian_maps(kp_t)
        f_s, f_t = feats[:b], feats[b:]
        keep = torch.prod(1 - g_s, dim=1, keepdim=True) * torch.prod(1 - g_t, dim=1, keepdim=True)
        moved = (g_t[:, :, None] * f_t[:, None]).sum(dim=1)  # target features at target keypoints
        transported = keep * f_s + moved
        recon = join_views(torch.sigmoid(self.decoder(transported)), v)
        join = self.detector.join_keypoints
        return recon, {"keypoints_source": join(kp_s), "keypoints_target": join(kp_t)}

    def loss(self, source: torch.Tensor, target: torch.Tensor, background: torch.Tensor | None = None,
             foreground_weight: float = 0.0) -> tuple[torch.Tensor, dict[str, float]]:
        """Reconstruction MSE; with a background image (3, H, W) and foreground_weight w > 0, pixels that
        differ from the background count 1 + w times (small objects then matter as much as the arm)."""
        recon, info = self(source, target)
        err = (recon - target) ** 2
        plain = err.mean()
        if background is None or foreground_weight <= 0:
            return plain, {"loss_recon": float(plain.detach())}
        fg = ((target - background[None]).abs().amax(dim=1, keepdim=True) > 0.1).float()
        weight = 1 + foreground_weight * fg
        loss = (err * weight).sum() / (weight.sum() * err.shape[1])
        return loss, {"loss_recon": float(plain.detach()), "loss_weighted": float(loss.detach())}


def images_to_tensor(images) -> torch.Tensor:
    """(B, H, W, 3) uint8 numpy -> (B, 3, H, W) float32 tensor in [0, 1]."""
    t = torch.as_tensor(images)
    if t.ndim == 3:
        t = t[None]
    return t.permute(0, 3, 1, 2).float().div_(255.0)


def detect_all(detector: KeypointDetector, images, batch: int = 256):
    """(N, H, W, 3) uint8 -> (N, K, 3) float32 numpy keypoints, batched, without gradients."""
    import numpy as np

    with torch.no_grad():
        return np.concatenate([detector(images_to_tensor(images[i:i + batch])).numpy()
                               for i in range(0, len(images), batch)]).astype(np.float32)
