"""Configs of the dynamics stage (no torch import: the CLI builds its flags from them)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class DynamicsConfig:
    """Architecture of the keypoint-space dynamics model f(z_t, q_t, q_t-1, u_t) -> (z_t+1, q_t+1)."""

    num_keypoints: int = 10
    """K; must equal the keypoint detector's K."""
    image_size: int = 64
    """Image side in px of the keypoints (they are normalised by it inside the model)."""
    hidden: int = 128
    """Width of each hidden layer."""
    layers: int = 2
    """Number of hidden layers."""
    ensemble: int = 3
    """Independently initialised members trained on different batches; predictions are their mean."""
    joint_prior: bool = True
    """Predict the joints as q + du (a position-controlled arm reaches its target within a 0.2 s step) plus a
    learned correction, instead of learning the whole change (which confuses command and momentum). Joint
    actions only."""
    state: str = "image"
    """What the keypoints are: "image" (x px, y px, intensity of the detector's heatmaps) or "points" (x, y, z m
    in the robot's base frame: the image keypoints lifted with the RGB-D camera's depth image and calibration,
    data recorded with `--sim render_depth=true`)."""
    actions: str = "joint"
    """What the model is driven by: "joint" (the 8-value joint-position command minus the joints: the paper's)
    or "cartesian" (the end-effector action of visirl_description.actions with its default ActionConfig: the
    grasp frame's step, its yaw and the finger opening, 5 values in [-1, 1], turned into a joint command by the
    robot's own IK)."""

    def __post_init__(self) -> None:
        if self.state not in ("image", "points"):
            raise ValueError(f"DynamicsConfig: state must be image or points, got {self.state!r}")
        if self.actions not in ("joint", "cartesian"):
            raise ValueError(f"DynamicsConfig: actions must be joint or cartesian, got {self.actions!r}")
        if not 1 <= self.num_keypoints <= 64:
            raise ValueError("DynamicsConfig: num_keypoints must be in [1, 64]")
        if self.image_size < 8:
            raise ValueError("DynamicsConfig: image_size must be >= 8")
        if self.hidden < 4 or not 1 <= self.layers <= 6 or not 1 <= self.ensemble <= 16:
            raise ValueError("DynamicsConfig: hidden >= 4, layers in [1, 6], ensemble in [1, 16]")


@dataclass(frozen=True)
class TrainDynamicsConfig:
    """Optimisation settings of dynamics training."""

    iterations: int = 4000
    """Optimiser steps."""
    batch_size: int = 256
    """Windows per step and ensemble member."""
    lr: float = 1e-3
    """Adam learning rate (cosine-decayed to a tenth)."""
    weight_decay: float = 1e-5
    """AdamW weight decay."""
    rollout_steps: int = 4
    """Length of the open-loop rollout in the loss (1 = one-step loss only)."""
    all_phases: bool = True
    """Use all 6 ways to cut the 30 Hz bags into 5 Hz steps (6x the transitions), not only step 0, 6, 12...; for
    exploration data with held joint offsets only the cut whose steps each see one offset
    (`visirl_dynamics.data.held_phases`)."""
    val_fraction: float = 0.15
    """Fraction of episodes held out for the validation loss (the last ones)."""
    checkpoint_every: int = 500
    """Steps between checkpoints (and validation losses)."""
    threads: int = 2
    """torch CPU threads."""
    seed: int = 0
    """Seed of the initial weights and of every batch."""
    device: str = "cpu"
    """cpu, cuda or cuda:N: where the training runs (a GPU is never needed; the checkpoint is the same)."""

    def __post_init__(self) -> None:
        if self.iterations < 1 or self.batch_size < 1 or self.checkpoint_every < 1:
            raise ValueError("TrainDynamicsConfig: iterations, batch_size, checkpoint_every must be >= 1")
        if not 0 < self.lr < 1 or self.weight_decay < 0 or not 0 <= self.val_fraction < 1:
            raise ValueError("TrainDynamicsConfig: lr in (0, 1), weight_decay >= 0, val_fraction in [0, 1)")
        if not 1 <= self.rollout_steps <= 20:
            raise ValueError("TrainDynamicsConfig: rollout_steps must be in [1, 20]")
        if self.threads < 1:
            raise ValueError("TrainDynamicsConfig: threads must be >= 1")
