"""`./visirl train dynamics`: train the keypoint-space dynamics model on recorded bags."""

from __future__ import annotations

import sys
from pathlib import Path

from visirl_dynamics.config import DynamicsConfig, TrainDynamicsConfig
from visirl_compute.flags import add_config_flags, config_from_args


def add_train_parser(train_verbs) -> None:
    p = train_verbs.add_parser("dynamics", help="train the keypoint-space dynamics model",
                               description="Train f(z_t, q_t, q_t-1, u_t) -> (z_t+1, q_t+1) on the 5 Hz transitions "
                                           "of demos/collect folders, with keypoints from a trained detector. "
                                           "Resumes from --out if it exists.")
    p.add_argument("--data", nargs="+", required=True, type=Path, help="demos / collect folders")
    p.add_argument("--keypoints", required=True, type=Path, help="keypoint checkpoint (./visirl train keypoints)")
    p.add_argument("--out", required=True, type=Path, help="checkpoint file to write (.safetensors)")
    p.add_argument("--no-resume", action="store_true", help="start afresh even if --out exists")
    add_config_flags(p, DynamicsConfig, exclude=("num_keypoints", "image_size"))
    add_config_flags(p, TrainDynamicsConfig)
    p.set_defaults(func=cmd_train_dynamics)


def cmd_train_dynamics(args) -> int:
    from visirl_dynamics.data import load_sequences
    from visirl_dynamics.train import train_dynamics
    from visirl_perception.train import load_detector
    from visirl_ros.bag import BagError
    from visirl_compute.checkpoint import CheckpointError

    try:
        detector = load_detector(args.keypoints)
        model_cfg = config_from_args(args, DynamicsConfig, num_keypoints=detector.cfg.num_keypoints,
                                     image_size=detector.cfg.image_size)
        train_cfg = config_from_args(args, TrainDynamicsConfig)
        seqs = load_sequences(args.data, args.keypoints, all_phases=train_cfg.all_phases)
        if args.no_resume and args.out.exists():
            args.out.unlink()
        record = train_dynamics(seqs, args.out, model_cfg, train_cfg,
                                data_info={"data": [str(d) for d in args.data], "keypoints": str(args.keypoints)})
    except (ValueError, BagError, CheckpointError, FloatingPointError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    err = record.get("val_errors")
    tail = ""
    if err:
        unit = err.get("keypoint_unit", "px")
        tail = (f"; held-out open loop: keypoints {err['keypoints_px'][0]:.2f} {unit} after 1 step, "
                f"{err['keypoints_px'][-1]:.2f} {unit} after {len(err['keypoints_px'])} "
                f"(no change: {err['no_change_keypoints_px'][0]:.2f} / {err['no_change_keypoints_px'][-1]:.2f})")
    print(f"dynamics: {train_cfg.iterations} iterations on {record['windows_train']} windows in "
          f"{record.get('seconds', 0):.0f} s{tail} -> {args.out} (+ {args.out.stem}_loss.png)")
    return 0
