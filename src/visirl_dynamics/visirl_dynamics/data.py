"""Recorded episodes -> keypoint-space sequences for dynamics (and later IRL): no rclpy.

An episode's 30 Hz frames go through the keypoint detector once; the result is cached beside the bags
(`<folder>/cache/keypoints_<hash>.npz`, keyed by the episode index and the detector checkpoint's bytes).
Cutting the 30 Hz stream into 5 Hz steps can start at control step 0..5: each start ("phase") gives one
5 Hz sequence, so one episode yields up to 6 sequences of transitions.

Where the episodes were recorded with the RGB-D camera's depth and its calibration (`--sim render_depth=true`),
each keypoint is lifted into a 3D point of the robot's base frame as well (visirl_perception.keypoints_3d), with
the calibration the bag carries (CameraInfo, /tf_static).

Conventions (shapes with T = 5 Hz steps, K keypoints):
  z       (T, K, 3)  keypoints (x px, y px, intensity)
  points  (T, K, 3)  the keypoints lifted into the base frame (m), where the episodes have depth
  q       (T, 9)     joint positions (7 arm rad + 2 fingers m)
  u       (T, 8)     absolute joint-position command in force over [t, t+1) (7 arm + finger), as recorded
The model's action is the command relative to the current joints, `relative_action(u, q)`, or the end-effector
action that reaches it (`model_inputs`, DynamicsConfig.actions).
"""

from __future__ import annotations

import functools
import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from visirl_ros.bag import BagError

if TYPE_CHECKING:
    import torch

CONTROL_PER_STEP = 6  # 30 Hz control steps per 5 Hz learning step
CACHE_FORMAT = "2"  # of the keypoint cache (2: with the lifted 3D points); part of its key


@dataclass
class Sequence:
    """One 5 Hz keypoint-space sequence (one phase of one episode)."""

    name: str
    z: np.ndarray  # (T, K, 3) float32
    q: np.ndarray  # (T, 9)
    u: np.ndarray  # (T, 8)
    gripper: np.ndarray  # (T, 3) privileged (evaluation only)
    small_cube: np.ndarray  # (T, 3) privileged (evaluation only)
    phase: list[str] = field(default_factory=list)  # expert phase per step (evaluation only)
    seed: int = -1
    points: np.ndarray | None = None  # (T, K, 3) float32 m in the base frame, where the episode has depth

    def __len__(self) -> int:
        return len(self.q)


def relative_action(u: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Absolute command(s) (..., 8) -> command minus current joints (..., 8); the finger uses joint 7."""
    return u - q[..., :8]


def model_inputs(seq: Sequence, state: str = "image", actions: str = "joint") -> tuple[np.ndarray, np.ndarray]:
    """A sequence's keypoints and actions as a DynamicsConfig with `state` and `actions` reads them: z (T, K, 3)
    (image keypoints, or the lifted points), and the relative commands (T, 8) or end-effector actions (T, 5)."""
    if state == "points":
        if seq.points is None:
            raise ValueError(f"{seq.name}: no 3D keypoints (record the episodes with --sim render_depth=true)")
        z = seq.points
    else:
        z = seq.z
    if actions == "cartesian":
        return z, _action_space().demo_actions(seq.q, seq.u).astype(np.float32)
    return z, relative_action(seq.u, seq.q)


@functools.lru_cache(maxsize=1)
def _action_space():
    """The default end-effector action space, built once (it reads the URDF: ~35 ms)."""
    from visirl_description.actions import ActionSpace

    return ActionSpace()


def _file_hash(path: Path) -> str:
    h = hashlib.sha1()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _encode_folder(folder: Path, keypoints_ckpt: Path, progress: bool) -> dict[str, np.ndarray]:
    """All episodes of a folder at 30 Hz with detected keypoints, as flat arrays + per-episode offsets."""
    from tqdm import tqdm

    from visirl_perception.keypoint_net import detect_all
    from visirl_perception.keypoints_3d import lift_keypoints
    from visirl_perception.train import load_detector
    from visirl_sim.dataset import load_dataset_names, load_episode

    detector = load_detector(keypoints_ckpt)
    names, control_hz = load_dataset_names(folder)
    parts: dict[str, list] = {k: [] for k in ("z", "points", "q", "u", "gripper", "small_cube", "phase", "seed",
                                             "length", "name", "step")}
    for name in tqdm(names, desc=f"keypoints {folder.name}", unit="ep", disable=not progress):
        ep = load_episode(folder / name, rate_hz=None, control_hz=control_hz)
        parts["z"].append(detect_all(detector, ep.images))
        if ep.depth is not None and ep.camera is not None and detector.cfg.views == 1:
            parts["points"].append(lift_keypoints(parts["z"][-1], ep.depth, ep.camera))
        parts["q"].append(ep.joint_position)
        parts["u"].append(ep.action)
        parts["gripper"].append(ep.gripper[:, :3])
        parts["small_cube"].append(ep.small_cube[:, :3])
        parts["phase"].append(np.array(ep.phase))
        parts["step"].append(ep.step)
        parts["seed"].append(ep.seed)
        parts["length"].append(len(ep))
        parts["name"].append(name)
    if len(parts["points"]) != len(parts["z"]):  # 3D points only where every episode has them
        parts.pop("points")
    arrays = {k: np.concatenate(v) for k, v in parts.items() if k not in ("seed", "length", "name")}
    arrays.update(seed=np.array(parts["seed"]), length=np.array(parts["length"]), name=np.array(parts["name"]))
    arrays["num_keypoints"] = np.array(detector.cfg.num_keypoints)
    arrays["image_size"] = np.array(detector.cfg.image_size)
    return arrays


def load_encoded(folder: str | Path, keypoints_ckpt: str | Path, progress: bool = True) -> dict[str, np.ndarray]:
    """The folder's episodes at 30 Hz with keypoints, from the cache when the data and detector match."""
    folder, keypoints_ckpt = Path(folder), Path(keypoints_ckpt)
    index = folder / "episodes.yaml"
    if not index.is_file():
        raise BagError(f"{folder}: no episodes.yaml (not a folder written by ./visirl demos or collect)")
    if not keypoints_ckpt.is_file():
        raise BagError(f"{keypoints_ckpt}: no such keypoint checkpoint")
    key = hashlib.sha1((CACHE_FORMAT + index.read_text() + _file_hash(keypoints_ckpt)).encode()).hexdigest()[:12]
    cache = folder / "cache" / f"keypoints_{key}.npz"
    if cache.is_file():
        try:
            with np.load(cache, allow_pickle=False) as f:
                return {k: f[k] for k in f.files}
        except (OSError, ValueError):
            pass  # a broken cache is rebuilt
    arrays = _encode_folder(folder, keypoints_ckpt, progress)
    cache.parent.mkdir(exist_ok=True)
    tmp = cache.with_name(f".{cache.name}.{os.getpid()}.tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, cache)
    return arrays


def sequences_from_encoded(arrays: dict[str, np.ndarray], phases: tuple[int, ...] = (0,)) -> list[Sequence]:
    """Cut each 30 Hz episode into 5 Hz sequences, one per start phase in `phases` (0..5).

    The 5 Hz action at step t is the command in force at the end of its 0.2 s interval (as in
    visirl_sim.dataset): the 30 Hz command of control step 6t + phase + 5.
    """
    seqs = []
    offsets = np.concatenate([[0], np.cumsum(arrays["length"])])
    for e, (a, b) in enumerate(zip(offsets[:-1], offsets[1:])):
        n = b - a
        for p in phases:
            idx = np.arange(p, n, CONTROL_PER_STEP)
            if len(idx) < 2:
                continue
            act = np.minimum(idx + CONTROL_PER_STEP - 1, n - 1)
            seqs.append(Sequence(
                name=f"{arrays['name'][e]}@{p}",
                z=arrays["z"][a:b][idx], q=arrays["q"][a:b][idx], u=arrays["u"][a:b][act],
                gripper=arrays["gripper"][a:b][idx], small_cube=arrays["small_cube"][a:b][idx],
                phase=[str(s) for s in arrays["phase"][a:b][idx]], seed=int(arrays["seed"][e]),
                points=arrays["points"][a:b][idx] if "points" in arrays else None))
    return seqs


def held_phases(folder: str | Path) -> tuple[int, ...]:
    """The start phases whose 5 Hz steps each see ONE command hold of the folder's expert: all six for smooth
    commands (the demonstrator's, or none recorded); only phase 0 when the expert added joint offsets held for
    `joint_offset_hold` control steps from step 0 (exploration data, `collect`) and that hold is a multiple of
    the 5 Hz step. Cut at another phase, an offset changes within the step and the step's action (its last
    command) carries the next offset, which acted only over the step's last control steps: a model trained on
    those learns a 20-30 % smaller response to the commands (a linear regression of the keypoint change on
    the command, on one pipeline's exploration data cut both ways). The same for an expert acting in the
    end-effector action space (ExpertConfig.action_space "cartesian"): it decides at steps 0, 6, 12..."""
    import yaml

    index = Path(folder) / "episodes.yaml"
    if not index.is_file():
        return tuple(range(CONTROL_PER_STEP))  # load_encoded names the missing index
    try:
        expert = (yaml.safe_load(index.read_text()) or {}).get("expert") or {}
        offsets = float(expert.get("joint_offset_std", 0.0) or 0.0)
    except (yaml.YAMLError, AttributeError, TypeError, ValueError) as exc:
        raise BagError(f"{index}: unreadable: {str(exc).splitlines()[0]}") from None
    if expert.get("action_space") == "cartesian":  # one end-effector action per 5 Hz step, from step 0
        return (0,)
    if not offsets:
        return tuple(range(CONTROL_PER_STEP))
    hold = int(expert.get("joint_offset_hold", 6))
    return (0,) if hold % CONTROL_PER_STEP == 0 else tuple(range(CONTROL_PER_STEP))


def load_sequences(folders: list[str | Path], keypoints_ckpt: str | Path, all_phases: bool = False,
                   progress: bool = True) -> list[Sequence]:
    """5 Hz keypoint sequences of every episode of the folders: with all_phases, one per start phase whose steps
    each see one command hold (`held_phases`: 6 per episode of smooth commands, 1 of held joint offsets)."""
    seqs: list[Sequence] = []
    k = None
    for folder in folders:
        phases = held_phases(folder) if all_phases else (0,)
        arrays = load_encoded(folder, keypoints_ckpt, progress)
        if k is not None and int(arrays["num_keypoints"]) != k:
            raise ValueError(f"{folder}: keypoints with K={int(arrays['num_keypoints'])}, others have K={k}")
        k = int(arrays["num_keypoints"])
        seqs += sequences_from_encoded(arrays, phases)
    if not seqs:
        raise BagError(f"no usable episode in {', '.join(map(str, folders))}")
    return seqs


@dataclass
class Windows:
    """Training windows of H+1 states: z (N, H+1, K, 3), q (N, H+2, 9) with q[:, 0] = q_{t-1}, du (N, H, 8)."""

    z: np.ndarray
    q: np.ndarray
    du: np.ndarray

    def __len__(self) -> int:
        return len(self.z)


def make_windows(seqs: list[Sequence], horizon: int, state: str = "image", actions: str = "joint") -> Windows:
    """Every window of `horizon` transitions inside a sequence; the step before the first is its own q_prev.
    `state` and `actions` as DynamicsConfig's (`model_inputs`)."""
    zs, qs, us = [], [], []
    for s in seqs:
        if len(s) < horizon + 1:
            continue
        q_prev = np.concatenate([s.q[:1], s.q])  # q_{t-1}; at t = 0 the arm was at rest
        z, du = model_inputs(s, state, actions)
        for t in range(len(s) - horizon):
            zs.append(z[t:t + horizon + 1])
            qs.append(q_prev[t:t + horizon + 2])
            us.append(du[t:t + horizon])
    if not zs:
        raise ValueError(f"no sequence is longer than {horizon} steps")
    return Windows(np.stack(zs).astype(np.float32), np.stack(qs).astype(np.float32),
                   np.stack(us).astype(np.float32))


@dataclass
class DemoBatch:
    """Demonstrations padded to a common length: z (D, T, K, 3) px, q (D, T, 9), true lengths (D,), and the
    demonstrator's commands u (D, T, 8) where known."""

    z: torch.Tensor
    q: torch.Tensor
    lengths: list[int]
    names: list[str]
    u: torch.Tensor | None = None

    def subset(self, idx) -> "DemoBatch":
        return DemoBatch(self.z[idx], self.q[idx], [self.lengths[i] for i in idx], [self.names[i] for i in idx],
                         None if self.u is None else self.u[idx])


def make_demo_batch(seqs, log=print, state: str = "image") -> DemoBatch:
    """Stack demo sequences (visirl_dynamics.data.Sequence); ValueError for mixed K or fewer than 2 steps.
    state "points": the keypoints are the lifted 3D points (DynamicsConfig.state), ValueError where missing."""
    if not seqs:
        raise ValueError("no demonstrations")
    if state == "points":
        import dataclasses

        seqs = [dataclasses.replace(s, z=model_inputs(s, "points")[0]) for s in seqs]
    ks = sorted({int(s.z.shape[1]) for s in seqs})
    if len(ks) > 1:
        raise ValueError(f"demonstrations have different numbers of keypoints: K in {ks}")
    short = [s.name for s in seqs if len(s) < 2]
    if short:
        raise ValueError(f"demonstrations with fewer than 2 steps: {', '.join(short)}")
    t = max(len(s) for s in seqs)
    lengths = [len(s) for s in seqs]
    if len(set(lengths)) > 1:
        log(f"demonstrations have {min(lengths)}-{t} steps: shorter ones are padded with their last step")

    def pad(a):
        return np.concatenate([a, np.repeat(a[-1:], t - len(a), axis=0)])

    import torch

    stack = lambda name: torch.from_numpy(np.stack([pad(getattr(s, name)) for s in seqs])).float()  # noqa: E731
    return DemoBatch(stack("z"), stack("q"), lengths, [s.name for s in seqs], stack("u"))
