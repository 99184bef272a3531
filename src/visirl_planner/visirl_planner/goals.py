"""Goal files: target keypoint trajectories for the MPC (no rclpy, no pickle).

A goal file is a .npz with `keypoints` (T, K, 3) float32 (x px, y px, intensity per 5 Hz step), or (D, T, K, 3)
for a set of D demonstrations, and `image_size`, optionally with the demonstrations' `joints` (D, T, 9) and
commands (`commands`, (D, T, 8)), which costs that score joints (task_frame) take their goal from; written from
a demonstration bag (or a folder of them) by `./visirl goal`. With mode 'relative' (the paper's relative demos) the MPC takes the demonstration whose first
keypoints are nearest to what it sees when an episode starts and shifts it to start there.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np


class GoalError(ValueError):
    """A missing or unusable goal file; the message names it."""


def save_goal(path: str | Path, keypoints: np.ndarray, image_size: int, source: str = "",
              joints: np.ndarray | None = None, commands: np.ndarray | None = None) -> Path:
    path = Path(path)
    kp = np.asarray(keypoints, dtype=np.float32)
    if kp.ndim not in (3, 4) or kp.shape[-1] != 3 or 0 in kp.shape:
        raise GoalError(f"{path}: keypoints must be (T, K, 3) or (D, T, K, 3), got {kp.shape}")
    extra = {}
    for name, arr, width in (("joints", joints, 9), ("commands", commands, 8)):
        if arr is not None:
            arr = np.asarray(arr, dtype=np.float32)
            if arr.shape != (*kp.shape[:-2], width):
                raise GoalError(f"{path}: {name} must be {(*kp.shape[:-2], width)}, got {arr.shape}")
            extra[name] = arr
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
    np.savez(tmp, keypoints=kp, image_size=np.array(int(image_size)), source=np.array(source), **extra)
    os.replace(tmp, path)
    return path


def load_goal(path: str | Path, expected_k: int | None = None) -> tuple[np.ndarray, int]:
    """(keypoints (D, T, K, 3): D = 1 for a single trajectory, image_size); GoalError (one line, naming the
    file) if unusable."""
    kp, size, _q, _u = load_goal_demos(path, expected_k)
    return kp, size


def load_goal_demos(path: str | Path, expected_k: int | None = None):
    """(keypoints (D, T, K, 3), image_size, joints (D, T, 9) or None, commands (D, T, 8) or None)."""
    path = Path(path)
    if not path.is_file():
        raise GoalError(f"{path}: no such goal file")
    try:
        with np.load(path, allow_pickle=False) as f:
            kp, size = np.asarray(f["keypoints"], dtype=np.float32), int(f["image_size"])
            q = np.asarray(f["joints"], dtype=np.float32) if "joints" in f.files else None
            u = np.asarray(f["commands"], dtype=np.float32) if "commands" in f.files else None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:  # npz files are zip archives
        raise GoalError(f"{path}: not a readable goal file ({(str(exc).splitlines() or [type(exc).__name__])[0][:100]})"
                        ) from None
    if kp.ndim not in (3, 4) or kp.shape[-1] != 3 or 0 in kp.shape or not np.all(np.isfinite(kp)):
        raise GoalError(f"{path}: keypoints must be finite with shape (T, K, 3) or (D, T, K, 3), got {kp.shape}")
    single = kp.ndim == 3
    kp = kp[None] if single else kp
    q, u = (None if a is None else (a[None] if single else a) for a in (q, u))
    for name, arr, width in (("joints", q, 9), ("commands", u, 8)):
        if arr is not None and (arr.shape != (*kp.shape[:2], width) or not np.all(np.isfinite(arr))):
            raise GoalError(f"{path}: {name} must be finite with shape {(*kp.shape[:2], width)}, got {arr.shape}")
    if expected_k is not None and kp.shape[2] != expected_k:
        raise GoalError(f"{path}: goal has K={kp.shape[2]} keypoints, the dynamics model expects K={expected_k}")
    return kp, size, q, u


def goal_from_demo(bag: str | Path, keypoints_ckpt: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The 5 Hz keypoint trajectory of one demonstration bag, through the keypoint detector: (T, K, 3); or, for
    a folder of demonstrations (with episodes.yaml), all of them, shorter ones padded with their last step: (D, T, K, 3).
    With them, the joints ((T, 9) / (D, T, 9)) and commands ((T, 8) / (D, T, 8)) of the same steps."""
    from visirl_perception.keypoint_net import detect_all
    from visirl_perception.train import load_detector
    from visirl_sim.dataset import load_episode

    bag = Path(bag)
    if (bag / "episodes.yaml").is_file():
        from visirl_dynamics.data import load_sequences
        from visirl_dynamics.data import make_demo_batch

        batch = make_demo_batch(load_sequences([bag], keypoints_ckpt, progress=False), log=lambda _t: None)
        return batch.z.numpy(), batch.q.numpy(), batch.u.numpy()
    detector = load_detector(keypoints_ckpt)
    ep = load_episode(bag, rate_hz=5)
    return detect_all(detector, ep.images), ep.joint_position, ep.action


def add_goal_parser(verbs) -> None:
    p = verbs.add_parser("goal", help="write an MPC goal file from a demonstration bag",
                         description="Detect the keypoints of a demonstration bag at 5 Hz and write them as a goal "
                                     "file (.npz) for mpc_node (-p goal:=FILE).")
    p.add_argument("--demo", required=True, type=Path,
                   help="one episode bag (e.g. DEMOS/demo_000), or a folder of them (DEMOS: every demonstration; "
                        "the MPC then starts from the one nearest to the scene)")
    p.add_argument("--keypoints", required=True, type=Path, help="keypoint checkpoint")
    p.add_argument("--out", required=True, type=Path, help="goal file to write (.npz)")
    p.set_defaults(func=cmd_goal)


def cmd_goal(args) -> int:
    import sys

    from visirl_perception.train import load_detector
    from visirl_ros.bag import BagError
    from visirl_compute.checkpoint import CheckpointError

    try:
        size = load_detector(args.keypoints).cfg.image_size
        kp, q, u = goal_from_demo(args.demo, args.keypoints)
        save_goal(args.out, kp, size, source=str(args.demo), joints=q, commands=u)
    except (BagError, CheckpointError, GoalError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    shape = f"{kp.shape[0]} demonstrations x " if kp.ndim == 4 else ""
    print(f"goal: {shape}{kp.shape[-3]} steps x {kp.shape[-2]} keypoints (with joints and commands) from {args.demo} "
          f"-> {args.out}")
    return 0
