"""Training of the dynamics model on keypoint sequences (no rclpy): `./visirl train dynamics`.

Loss: open-loop rollouts of `rollout_steps` transitions from recorded windows, driven by the recorded
actions; each member rolls out its own batch and is scored at every step by the squared error of the
state, in units of the typical one-step change of each coordinate (so joints and keypoints weigh alike).
Batches come from a generator seeded by (seed, step, member): a stopped run resumed from its checkpoint
ends with the same weights. Outputs beside the checkpoint: <stem>.json (config, curves), <stem>_loss.png.
"""

from __future__ import annotations

import math
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from visirl_dynamics.config import DynamicsConfig, TrainDynamicsConfig
from visirl_dynamics.data import Sequence, Windows, make_windows
from visirl_dynamics.model import DynamicsModel
from visirl_compute.checkpoint import CheckpointError, load_checkpoint, restore, save_checkpoint
from visirl_compute.training import TrainingLoop, plot_loss, write_record

CHECKPOINT_KIND = "dynamics"


def split_episodes(seqs: list[Sequence], val_fraction: float) -> tuple[list[Sequence], list[Sequence]]:
    """Hold out the last episodes (all phases of an episode stay on one side)."""
    episodes = list(dict.fromkeys(s.name.split("@")[0] + f"#{s.seed}" for s in seqs))
    n_val = max(1, int(round(val_fraction * len(episodes)))) if val_fraction and len(episodes) > 1 else 0
    val = set(episodes[len(episodes) - n_val:])
    key = [s.name.split("@")[0] + f"#{s.seed}" for s in seqs]
    return [s for s, k in zip(seqs, key) if k not in val], [s for s, k in zip(seqs, key) if k in val]


def _tensors(w: Windows, idx, device=None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    return tuple(torch.from_numpy(a[idx]).to(device) for a in (w.z, w.q, w.du))


def rollout_loss(model: DynamicsModel, z: torch.Tensor, q: torch.Tensor, du: torch.Tensor) -> torch.Tensor:
    """Windows per member: z (E, B, H+1, K, 3), q (E, B, H+2, 9) (q[:, :, 0] = q_t-1), du (E, B, H, 8)."""
    scale = 1.0 / model.z_units().to(z)
    zt, qt, qp = z[:, :, 0], q[:, :, 1], q[:, :, 0]
    losses = []
    for t in range(du.shape[2]):
        z_next, q_next = model.step_members(zt, qt, qp, du[:, :, t])
        ez = ((z_next - z[:, :, t + 1]) * scale).flatten(-2)
        eq = q_next - q[:, :, t + 2]
        err = torch.cat([ez, eq], -1) / model.out_std
        losses.append(err.pow(2).mean())
        qp, zt, qt = qt, z_next, q_next
    return torch.stack(losses).mean()


@torch.no_grad()
def open_loop_errors(model: DynamicsModel, w: Windows) -> dict[str, list[float]]:
    """Ensemble-mean open-loop errors at each horizon step: keypoints (`model.error_unit`: px of image x/y, or cm
    of 3D points; the keys keep the name keypoints_px), joints (rad, arm)."""
    device = model.out_std.device
    z, q, du = (torch.from_numpy(a).to(device) for a in (w.z, w.q, w.du))
    zp, qp = model.rollout(z[:, 0], q[:, 1], q[:, 0], du)
    kp = model.keypoint_error(zp[:, 1:], z[:, 1:]).mean(dim=(0, 2))
    jt = (qp[:, 1:, :7] - q[:, 2:, :7]).abs().mean(dim=(0, 2))
    kp0 = model.keypoint_error(z[:, :1], z[:, 1:]).mean(dim=(0, 2))
    jt0 = (q[:, 1:2, :7] - q[:, 2:, :7]).abs().mean(dim=(0, 2))
    return {"keypoints_px": kp.tolist(), "joints_rad": jt.tolist(), "keypoint_unit": model.error_unit,
            "no_change_keypoints_px": kp0.tolist(), "no_change_joints_rad": jt0.tolist()}


def _lr_at(cfg: TrainDynamicsConfig, step: int) -> float:
    return cfg.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(step, cfg.iterations) / cfg.iterations)))


def train_dynamics(seqs: list[Sequence], out: str | Path, model_cfg: DynamicsConfig, cfg: TrainDynamicsConfig,
                   resume: bool = True, progress: bool = True, stop_after: int | None = None,
                   data_info: dict | None = None) -> dict:
    """Train (or resume) and write the checkpoint, its JSON record and the loss PNG; returns the record."""
    out = Path(out)
    from visirl_compute.threads import process_budget

    budget = process_budget(cfg.threads)  # the thread policy: its share of the cores, re-read while it trains
    k = int(seqs[0].z.shape[1])
    if k != model_cfg.num_keypoints or any(s.z.shape[1] != k for s in seqs):
        raise ValueError(f"keypoints have K={sorted({int(s.z.shape[1]) for s in seqs})}, the model "
                         f"num_keypoints={model_cfg.num_keypoints}")
    train_seqs, val_seqs = split_episodes(seqs, cfg.val_fraction)
    inputs = {"state": model_cfg.state, "actions": model_cfg.actions}
    train_w = make_windows(train_seqs, cfg.rollout_steps, **inputs)
    val_w = make_windows([s for s in val_seqs if s.name.endswith("@0")] or val_seqs, min(10, cfg.rollout_steps * 2),
                         **inputs) if val_seqs else None
    torch.manual_seed(cfg.seed)
    model = DynamicsModel(model_cfg)
    flat = lambda a: torch.from_numpy(a)  # noqa: E731
    model.set_normalization(flat(train_w.z[:, 0]), flat(train_w.q[:, 1]), flat(train_w.q[:, 0]),
                            flat(train_w.du[:, 0]), flat(train_w.z[:, 1]), flat(train_w.q[:, 2]))
    from visirl_compute.precision import resolve_device

    device = resolve_device(cfg.device)
    model.to(device)
    optim = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    record = {"model": asdict(model_cfg), "train": asdict(cfg), "device": str(device), "curve": [], "val_curve": [],
              "windows_train": len(train_w), "sequences_train": len(train_seqs), "sequences_val": len(val_seqs),
              "data": data_info or {}}
    step = 0
    if resume and out.exists():
        tensors, meta = load_checkpoint(out, CHECKPOINT_KIND)
        if meta["config"]["model"] != asdict(model_cfg):
            raise CheckpointError(f"{out}: was trained with another model config; use a new --out")
        step = restore(tensors, meta, model, optim)
        record = meta["extra"]["record"]
        print(f"resuming {out} at step {step}/{cfg.iterations}", file=sys.stderr)
    loop = TrainingLoop(record, budget, step, cfg.iterations, cfg.checkpoint_every, stop_after, "train dynamics",
                        progress, postfix_every=50, postfix_format=".4f")
    n, e = len(train_w), model_cfg.ensemble
    for step in loop.steps():
        for g in optim.param_groups:
            g["lr"] = _lr_at(cfg, step)
        idx = np.stack([np.random.default_rng([cfg.seed, step, m]).integers(0, n, cfg.batch_size) for m in range(e)])
        z, q, du = _tensors(train_w, idx, device)
        loss = rollout_loss(model, z, q, du)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"loss became {float(loss)} at step {step}; lower --lr")
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
        if loop.finish(loss.item()):
            if val_w is not None:
                err = open_loop_errors(model, val_w)
                record["val_curve"].append([loop.step, err["keypoints_px"][0], err["keypoints_px"][-1],
                                            err["joints_rad"][0], err["joints_rad"][-1]])
                record["val_errors"] = err
            loop.account()
            save_checkpoint(out, CHECKPOINT_KIND, model, {"model": asdict(model_cfg), "train": asdict(cfg)},
                            loop.step, optim, extra={"record": record})
    if not loop.close():
        return record
    write_record(out, record)
    ylabel = f"{record['train']['rollout_steps']}-step rollout loss (standardised)"
    plot_loss(out, record, "dynamics training", ylabel,
              [(1, "o-", "keypoints, 1 step (px)"), (2, "s-", "keypoints, last step (px)")],
              val_panel=("held-out episodes", "held-out open-loop error (px)"))
    return record


def load_dynamics(path: str | Path) -> DynamicsModel:
    """The DynamicsModel of a dynamics checkpoint, in eval mode; CheckpointError if unusable."""
    tensors, meta = load_checkpoint(path, CHECKPOINT_KIND)
    try:
        cfg = DynamicsConfig(**meta["config"]["model"])
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: bad model config in checkpoint ({exc})") from None
    model = DynamicsModel(cfg)
    state = {k[len("model/"):]: v for k, v in tensors.items() if k.startswith("model/")}
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        raise CheckpointError(f"{path}: weights do not fit the model ({str(exc).splitlines()[0]})") from None
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    return model
