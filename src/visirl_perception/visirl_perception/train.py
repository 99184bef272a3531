"""Training of the keypoint autoencoder on recorded frames (no rclpy): `./visirl train keypoints`.

Frame pairs (source, target): half from one episode (the arm moves, the scene stays), half from any two
frames (the small cube is elsewhere: within-episode pairs alone rarely put a keypoint on it, since it does
not move until grasped). Batches are drawn from a generator seeded by (seed, iteration), so a run stopped
and resumed from its checkpoint draws the same batches and ends with the same weights.
Outputs beside the checkpoint: <stem>.json (config, curves), <stem>_loss.png, <stem>_keypoints.png.
"""

from __future__ import annotations

import math
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from visirl_perception.config import KeypointConfig, TrainKeypointsConfig
from visirl_perception.keypoint_net import Transporter, images_to_tensor
from visirl_compute.checkpoint import CheckpointError, load_checkpoint, restore, save_checkpoint
from visirl_compute.training import TrainingLoop, plot_loss, write_record

CHECKPOINT_KIND = "keypoints"


def load_frames(data_dirs: list[str | Path], rate_hz: int) -> list[np.ndarray]:
    """Per-episode frame arrays (T, H, W, 3) uint8 from `demos`/`collect` folders."""
    from visirl_sim.dataset import load_dataset

    episodes = []
    for d in data_dirs:
        episodes += [e.images for e in load_dataset(d, rate_hz=rate_hz)]
    return episodes


class PairSampler:
    """Draws (source, target) frame batches; the same (seed, step) always gives the same batch."""

    def __init__(self, episodes: list[np.ndarray], cross_fraction: float, seed: int):
        self.episodes = episodes
        self.offsets = np.cumsum([0] + [len(e) for e in episodes])
        self.all = np.concatenate(episodes)
        self.cross = cross_fraction
        self.seed = seed

    def batch(self, step: int, size: int) -> tuple[np.ndarray, np.ndarray]:
        rng = np.random.default_rng([self.seed, step])
        src, tgt = np.empty(size, dtype=np.int64), np.empty(size, dtype=np.int64)
        for i in range(size):
            if rng.random() < self.cross:
                src[i], tgt[i] = rng.integers(0, len(self.all), 2)
            else:
                e = rng.integers(0, len(self.episodes))
                src[i], tgt[i] = self.offsets[e] + rng.integers(0, len(self.episodes[e]), 2)
        return self.all[src], self.all[tgt]


def _lr_at(cfg: TrainKeypointsConfig, step: int) -> float:
    return cfg.lr * (0.25 if step >= 0.75 * cfg.iterations else 1.0)


def train_keypoints(episodes: list[np.ndarray], out: str | Path, model_cfg: KeypointConfig,
                    cfg: TrainKeypointsConfig, resume: bool = True, progress: bool = True,
                    stop_after: int | None = None, cameras: dict | None = None) -> dict:
    """Train (or resume) and write the checkpoint, its JSON record and the PNGs; returns the record.

    stop_after: end this call after that many steps (checkpointed), as if interrupted there.
    cameras: the camera_* SimConfig fields the frames were recorded with, if not the defaults
    (`visirl_sim.record.recorded_cameras`); kept in the checkpoint, so that whoever runs the detector
    renders what it was trained on (`sim_config_for`).
    """
    out = Path(out)
    from visirl_compute.threads import process_budget

    budget = process_budget(cfg.threads)  # the thread policy: its share of the cores, re-read while it trains
    if len(episodes) < 2:
        raise ValueError("need at least 2 episodes (one is held out for validation)")
    shape = (model_cfg.image_size, model_cfg.image_width, 3)
    if any(e.shape[1:] != shape for e in episodes):
        raise ValueError(f"frames must all be {shape[1]}x{shape[0]} RGB (width x height; --views "
                         f"{model_cfg.views}, --image-size {model_cfg.image_size}), got "
                         f"{sorted({e.shape[1:] for e in episodes})}")
    n_val = max(1, int(round(cfg.val_fraction * len(episodes)))) if cfg.val_fraction else 0
    train_eps, val_eps = episodes[: len(episodes) - n_val], episodes[len(episodes) - n_val:]
    from visirl_compute import precision as prec

    device = prec.resolve_device(cfg.device)
    precision = prec.resolve_for(cfg.precision, device)
    torch.manual_seed(cfg.seed)
    model = Transporter(model_cfg).to(memory_format=torch.channels_last)  # oneDNN's fast layout on CPU
    model.to(device)
    optim = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    seen = {"cameras": dict(cameras)} if cameras else {}
    saved = {"model": asdict(model_cfg), "train": asdict(cfg), **seen}
    record = {**saved, "precision": precision, "device": str(device), "curve": [], "val_curve": [],
              "frames_train": int(sum(len(e) for e in train_eps)), "frames_val": int(sum(len(e) for e in val_eps))}
    step = 0
    if resume and out.exists():
        tensors, meta = load_checkpoint(out, CHECKPOINT_KIND)
        if meta["config"]["model"] != asdict(model_cfg):
            raise CheckpointError(f"{out}: was trained with another model config; use a new --out")
        if meta["config"].get("cameras", {}) != saved.get("cameras", {}):
            raise CheckpointError(f"{out}: was trained on frames of other cameras; use a new --out")
        step = restore(tensors, meta, model, optim)
        record = meta["extra"]["record"]
        if record.get("precision", "fp32") != precision:  # e.g. resumed on another machine
            record["precision"] = f"{record.get('precision', 'fp32')} then {precision} from step {step}"
        print(f"resuming {out} at step {step}/{cfg.iterations}", file=sys.stderr)
    sampler = PairSampler(train_eps, cfg.cross_episode_fraction, cfg.seed)
    # The scene without the things that move: the per-pixel median of (a sample of) the training frames.
    sample = sampler.all[:: max(1, len(sampler.all) // 500)]
    background = (images_to_tensor(np.median(sample, axis=0).astype(np.uint8))[0].to(device)
                  if cfg.foreground_weight else None)
    val_sampler = PairSampler(val_eps, cfg.cross_episode_fraction, cfg.seed + 1) if val_eps else None
    loop = TrainingLoop(record, budget, step, cfg.iterations, cfg.checkpoint_every, stop_after, "train keypoints",
                        progress)
    model.train()
    for step in loop.steps():
        for g in optim.param_groups:
            g["lr"] = _lr_at(cfg, step)
        src, tgt = sampler.batch(step, cfg.batch_size)
        with prec.autocast_on(precision, device):
            loss, info = model.loss(_channels_last(src, device), _channels_last(tgt, device), background,
                                    cfg.foreground_weight)
        if not math.isfinite(info["loss_recon"]):
            raise FloatingPointError(f"loss became {info['loss_recon']} at step {step}; lower --lr")
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
        if loop.finish(info["loss_recon"]):
            if val_sampler is not None:
                record["val_curve"].append([loop.step, validation_loss(model, val_sampler, cfg.batch_size)])
            loop.account()
            save_checkpoint(out, CHECKPOINT_KIND, model, saved, loop.step, optim, extra={"record": record})
    if not loop.close():
        return record
    write_record(out, record)
    plot_loss(out, record, "keypoint autoencoder", "reconstruction MSE", [(1, "o-", "held-out episodes")],
              train_label="train (batch)")
    plot_keypoint_grid(out, model.cpu(), val_eps or train_eps)
    return record


def _channels_last(images, device=None) -> torch.Tensor:
    return images_to_tensor(images).to(device).contiguous(memory_format=torch.channels_last)


@torch.no_grad()
def validation_loss(model: Transporter, sampler: PairSampler, batch_size: int, batches: int = 8) -> float:
    model.eval()
    device = next(model.parameters()).device
    losses = [float(model.loss(images_to_tensor(s).to(device), images_to_tensor(t).to(device))[0])
              for s, t in (sampler.batch(10_000_000 + i, batch_size) for i in range(batches))]
    model.train()
    return float(np.mean(losses))


@torch.no_grad()
def plot_keypoint_grid(out: Path, model: Transporter, episodes: list[np.ndarray], n: int = 6) -> Path:
    """Frames with their keypoints beside the reconstruction of each from the episode's first frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    model.eval()
    ep = episodes[0]
    views = model.cfg.views
    n = n if views == 1 else max(3, n // views + 1)  # side-by-side frames are wider: fewer per row
    idx = np.linspace(0, len(ep) - 1, n).astype(int)
    target = images_to_tensor(ep[idx])
    source = images_to_tensor(np.repeat(ep[:1], n, axis=0))
    recon, info = model(source, target)
    kp = info["keypoints_target"].numpy()
    fig, axes = plt.subplots(2, n, figsize=(2 * n * views, 4.2), dpi=110)
    colors = plt.cm.tab20(np.linspace(0, 1, kp.shape[1]))
    for j in range(n):
        axes[0, j].imshow(ep[idx[j]])
        axes[0, j].scatter(kp[j, :, 0] - 0.5, kp[j, :, 1] - 0.5, s=30 * kp[j, :, 2] + 4, c=colors,
                           edgecolors="white", linewidths=0.5)
        axes[0, j].set_title(f"frame {idx[j]}", fontsize=8)
        axes[1, j].imshow(recon[j].permute(1, 2, 0).numpy())
        for ax in axes[:, j]:
            ax.axis("off")
    axes[1, 0].set_title("reconstruction", fontsize=8, loc="left")
    fig.tight_layout()
    path = out.with_name(out.stem + "_keypoints.png")
    fig.savefig(path)
    plt.close(fig)
    model.train()
    return path


def load_detector(path: str | Path):
    """The KeypointDetector of a keypoint checkpoint, in eval mode; CheckpointError if unusable."""
    from visirl_perception.keypoint_net import KeypointDetector

    tensors, meta = load_checkpoint(path, CHECKPOINT_KIND)
    try:
        cfg = KeypointConfig(**meta["config"]["model"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: bad model config in checkpoint ({exc})") from None
    detector = KeypointDetector(cfg)
    detector.cameras = dict(meta["config"].get("cameras", {}))
    prefix = "model/detector."
    state = {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}
    try:
        detector.load_state_dict(state)
    except RuntimeError as exc:
        raise CheckpointError(f"{path}: weights do not fit the detector ({str(exc).splitlines()[0]})") from None
    detector.eval()
    return detector


def sim_config_for(detector, **fields):
    """The SimConfig whose camera images `detector` reads: its image size, views and the cameras it was
    trained on (from the checkpoint), plus `fields` (other SimConfig fields)."""
    from visirl_sim.config import SimConfig

    return SimConfig.from_mapping({**detector.cameras, **fields,
                                   "image_size": detector.cfg.image_size, "camera_views": detector.cfg.views})
