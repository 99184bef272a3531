"""Goal files: target keypoint trajectories for the MPC (no rclpy, no pickle).

A goal file is a .npz with `keypoints` (T, K, 3) float32 (x px, y px, intensity per 5 Hz step) and
`image_size`; written from a demonstration bag by `./visirl goal`. With mode 'relative' (the paper's
relative demos) the MPC shifts the trajectory so that it starts at the keypoints it sees when it starts.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


class GoalError(ValueError):
    """A missing or unusable goal file; the message names it."""


def save_goal(path: str | Path, keypoints: np.ndarray, image_size: int, source: str = "") -> Path:
    path = Path(path)
    kp = np.asarray(keypoints, dtype=np.float32)
    if kp.ndim != 3 or kp.shape[-1] != 3 or not len(kp):
        raise GoalError(f"{path}: keypoints must be (T, K, 3), got {kp.shape}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
    np.savez(tmp, keypoints=kp, image_size=np.array(int(image_size)), source=np.array(source))
    os.replace(tmp, path)
    return path


def load_goal(path: str | Path, expected_k: int | None = None) -> tuple[np.ndarray, int]:
    """(keypoints (T, K, 3), image_size); GoalError (one line, naming the file) if unusable."""
    path = Path(path)
    if not path.is_file():
        raise GoalError(f"{path}: no such goal file")
    try:
        with np.load(path, allow_pickle=False) as f:
            kp, size = np.asarray(f["keypoints"], dtype=np.float32), int(f["image_size"])
    except (OSError, ValueError, KeyError) as exc:
        raise GoalError(f"{path}: not a readable goal file ({str(exc).splitlines()[0][:100]})") from None
    if kp.ndim != 3 or kp.shape[-1] != 3 or not len(kp) or not np.all(np.isfinite(kp)):
        raise GoalError(f"{path}: keypoints must be finite with shape (T, K, 3), got {kp.shape}")
    if expected_k is not None and kp.shape[1] != expected_k:
        raise GoalError(f"{path}: goal has K={kp.shape[1]} keypoints, the dynamics model expects K={expected_k}")
    return kp, size


def goal_from_demo(bag: str | Path, keypoints_ckpt: str | Path) -> np.ndarray:
    """The 5 Hz keypoint trajectory of one demonstration bag, through the keypoint detector."""
    from visirl_perception.keypoint_net import detect_all
    from visirl_perception.train import load_detector
    from visirl_sim.dataset import load_episode

    detector = load_detector(keypoints_ckpt)
    return detect_all(detector, load_episode(bag, rate_hz=5).images)


def add_goal_parser(verbs) -> None:
    p = verbs.add_parser("goal", help="write an MPC goal file from a demonstration bag",
                         description="Detect the keypoints of a demonstration bag at 5 Hz and write them as a goal "
                                     "file (.npz) for mpc_node (-p goal:=FILE).")
    p.add_argument("--demo", required=True, type=Path, help="one episode bag (e.g. DEMOS/demo_000)")
    p.add_argument("--keypoints", required=True, type=Path, help="keypoint checkpoint")
    p.add_argument("--out", required=True, type=Path, help="goal file to write (.npz)")
    p.set_defaults(func=cmd_goal)


def cmd_goal(args) -> int:
    import sys

    from visirl_perception.train import load_detector
    from visirl_tools.bag import BagError
    from visirl_tools.checkpoint import CheckpointError

    try:
        size = load_detector(args.keypoints).cfg.image_size
        kp = goal_from_demo(args.demo, args.keypoints)
        save_goal(args.out, kp, size, source=str(args.demo))
    except (BagError, CheckpointError, GoalError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"goal: {kp.shape[0]} steps x {kp.shape[1]} keypoints from {args.demo} -> {args.out}")
    return 0
