"""`./visirl train keypoints`: train the keypoint detector on recorded bags."""

from __future__ import annotations

import sys
from pathlib import Path

from visirl_perception.config import KeypointConfig, TrainKeypointsConfig
from visirl_compute.flags import add_config_flags, config_from_args


def add_train_parser(train_verbs) -> None:
    p = train_verbs.add_parser("keypoints", help="train the unsupervised keypoint detector",
                               description="Train the Transporter-style keypoint autoencoder on the frames of "
                                           "demos/collect folders. Resumes from --out if it exists.")
    p.add_argument("--data", nargs="+", required=True, type=Path, help="demos / collect folders")
    p.add_argument("--out", required=True, type=Path, help="checkpoint file to write (.safetensors)")
    p.add_argument("--no-resume", action="store_true", help="start afresh even if --out exists")
    add_config_flags(p, KeypointConfig)
    add_config_flags(p, TrainKeypointsConfig)
    p.set_defaults(func=cmd_train_keypoints)


def cmd_train_keypoints(args) -> int:
    from visirl_perception.train import load_frames, train_keypoints  # torch: only when training
    from visirl_sim.record import recorded_cameras
    from visirl_ros.bag import BagError
    from visirl_compute.checkpoint import CheckpointError

    try:
        model_cfg = config_from_args(args, KeypointConfig)
        train_cfg = config_from_args(args, TrainKeypointsConfig)
        episodes = load_frames(args.data, train_cfg.frame_rate_hz)
        if args.no_resume and args.out.exists():
            args.out.unlink()
        record = train_keypoints(episodes, args.out, model_cfg, train_cfg, cameras=recorded_cameras(args.data))
    except (ValueError, BagError, CheckpointError, FloatingPointError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    val = record["val_curve"][-1][1] if record["val_curve"] else float("nan")
    print(f"keypoints: {train_cfg.iterations} iterations on {record['frames_train']} frames in "
          f"{record.get('seconds', 0):.0f} s; held-out reconstruction MSE {val:.5f} -> {args.out} "
          f"(+ {args.out.stem}_loss.png, {args.out.stem}_keypoints.png)")
    return 0
