"""Configs of the perception stage (no torch import: the CLI builds its flags from them)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class KeypointConfig:
    """Architecture of the keypoint autoencoder."""

    num_keypoints: int = 10
    """K, the number of keypoints in all (with several views, K / views in each view)."""
    image_size: int = 64
    """Height of the input image in pixels, and the width of each view (the camera's image_size)."""
    views: int = 1
    """Camera views side by side in one image (the simulator's camera_views): the image is views x
    image_size wide, and each view gets its own K / views keypoints from the same network."""
    channels: int = 32
    """Width of the first convolution block (the second block has twice this)."""
    feature_channels: int = 32
    """Channels of the transported feature map."""
    gaussian_std: float = 0.1
    """Std of the Gaussian keypoint maps in normalised [-1, 1] coordinates (at heatmap_stride 4, 0.05 froze
    keypoints; at 2, 0.04 trains and gave the best probes: src/visirl_bringup/config/pipeline_two_views.yaml)."""
    heatmap_stride: int = 4
    """Image pixels per heatmap cell: 4 (heatmaps a quarter of the view), or 2 for finer heatmaps and
    transported feature maps (the encoders' second block then runs at half resolution: about 2.6x the
    cost at the same channels, so pair it with fewer channels)."""

    def __post_init__(self) -> None:
        if not 1 <= self.num_keypoints <= 64:
            raise ValueError("KeypointConfig: num_keypoints must be in [1, 64]")
        if self.views not in (1, 2) or self.num_keypoints % self.views:
            raise ValueError("KeypointConfig: views must be 1 or 2 and divide num_keypoints")
        if self.image_size % 4 or not 16 <= self.image_size <= 256:
            raise ValueError("KeypointConfig: image_size must be a multiple of 4 in [16, 256]")
        if self.channels < 4 or self.feature_channels < 4:
            raise ValueError("KeypointConfig: channels and feature_channels must be >= 4")
        if self.heatmap_stride not in (2, 4):
            raise ValueError("KeypointConfig: heatmap_stride must be 2 or 4")
        if not 0 < self.gaussian_std < 1:
            raise ValueError("KeypointConfig: gaussian_std must be in (0, 1)")

    @property
    def keypoints_per_view(self) -> int:
        """K / views: the heatmaps the network computes for each view."""
        return self.num_keypoints // self.views

    @property
    def image_width(self) -> int:
        """Width of the input image in pixels: views x image_size."""
        return self.views * self.image_size

    @property
    def map_size(self) -> int:
        """Side of the heatmaps and feature maps of one view (image_size / heatmap_stride)."""
        return self.image_size // self.heatmap_stride


@dataclass(frozen=True)
class TrainKeypointsConfig:
    """Optimisation settings of keypoint training."""

    iterations: int = 2500
    """Optimiser steps."""
    batch_size: int = 16
    """Frame pairs per step."""
    lr: float = 1e-3
    """Adam learning rate (a quarter of it for the last quarter of the steps)."""
    cross_episode_fraction: float = 0.5
    """Fraction of pairs drawn across episodes (the rest within one episode)."""
    foreground_weight: float = 0.0
    """Extra weight of pixels that differ from the median background frame (0 = plain MSE)."""
    frame_rate_hz: int = 10
    """Rate at which frames are taken from the 30 Hz bags."""
    val_fraction: float = 0.15
    """Fraction of episodes held out for the validation loss (the last ones)."""
    checkpoint_every: int = 250
    """Steps between checkpoints (and validation losses)."""
    threads: int = 2
    """torch CPU threads."""
    seed: int = 0
    """Seed of the initial weights and of every batch."""
    precision: str = "auto"
    """fp32, bf16 (the forward pass under bfloat16 autocast, channels-last; weights stay float32) or auto: bf16
    where the CPU has AMX / AVX512-BF16 (~2.5x faster here), else fp32 (visirl_compute.precision)."""
    device: str = "cpu"
    """cpu, cuda or cuda:N: where the training runs (a GPU is never needed; the checkpoint is the same)."""

    def __post_init__(self) -> None:
        if self.iterations < 1 or self.batch_size < 1 or self.checkpoint_every < 1:
            raise ValueError("TrainKeypointsConfig: iterations, batch_size, checkpoint_every must be >= 1")
        if not 0 < self.lr < 1 or not 0 <= self.cross_episode_fraction <= 1 or not 0 <= self.val_fraction < 1:
            raise ValueError("TrainKeypointsConfig: lr in (0, 1), fractions in [0, 1]")
        if self.foreground_weight < 0:
            raise ValueError("TrainKeypointsConfig: foreground_weight must be >= 0")
        from visirl_compute.precision import PRECISIONS, is_device_name

        if not is_device_name(self.device):
            raise ValueError(f"TrainKeypointsConfig: device must be cpu, cuda or cuda:N, got {self.device!r}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"TrainKeypointsConfig: precision must be auto, fp32 or bf16, got {self.precision!r}")
        if 30 % self.frame_rate_hz:
            raise ValueError("TrainKeypointsConfig: frame_rate_hz must divide 30")
