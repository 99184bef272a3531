"""Seeing at every decision (no rclpy): where the cube and the target are, re-estimated from each frame's keypoints.

A cost that can locate the objects in one frame (task_frame: `locate`, `locate_target`) gives one measurement
per object per decision. The hand hides them: on this project's one-camera detector the cube keypoint is
within ~1 cm of the cube while the grasp frame is more than 15 cm away and 5-12 cm off once it is within 10 cm
(`docs/experiments/2026-12-16-seeing.md`). So each object is tracked with the gating a real robot would use:

- **visibility gate**: a measurement counts only while the grasp frame (forward kinematics of the measured
  joints: proprioception, not vision) is more than `clear_radius` from the object's current estimate; closer,
  the estimate is *held* (the object is taken not to move while the hand covers it) and the decision counts as
  hidden;
- **innovation gate**: a visible measurement within `gate` of the estimate refines it (exponential smoothing
  with weight `smoothing`: averaging the noise of several frames);
- **confirmed jumps**: a visible measurement farther than `gate` is a candidate; the object has *moved* when
  the next visible measurement agrees with it within `agree` (two frames, 0.2 s apart), and the estimate jumps
  there. A single outlier (a keypoint that slipped for one frame) is dropped.

The cube is tracked until the fingers close on it (then it moves with the hand); the target throughout.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class TrackStats:
    """Counts over an episode, per object: what the filter did with each decision's measurement."""

    measured: int = 0
    """decisions with a measurement (the object tracked)."""
    hidden: int = 0
    """the hand within clear_radius: measurement ignored, estimate held."""
    refined: int = 0
    """visible and within gate: smoothed in."""
    outliers: int = 0
    """visible, beyond gate, not (yet) confirmed: dropped."""
    jumps: int = 0
    """confirmed moves: the estimate jumped."""

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class ObjectTrack:
    """One object's estimate (xy, m) and the filter of the module docstring."""

    clear_radius: float
    gate: float
    agree: float
    smoothing: float
    height: float = 0.0
    """m: the object's reference height above the ground (its centre, or the target's top) for the hand's
    3D distance."""
    estimate: np.ndarray | None = None
    candidate: np.ndarray | None = None
    stats: TrackStats = field(default_factory=TrackStats)

    def reset(self, xy) -> None:
        self.estimate = np.asarray(xy, dtype=np.float64).copy()
        self.candidate = None

    def hidden_by(self, hand_xyz) -> bool:
        """Whether the hand is within clear_radius of the estimate."""
        obj = np.array([*self.estimate, self.height])
        return bool(np.linalg.norm(np.asarray(hand_xyz, dtype=np.float64) - obj) < self.clear_radius)

    def update(self, xy, hand_xyz) -> bool:
        """One decision's measurement; True when the estimate jumped (a confirmed move)."""
        xy = np.asarray(xy, dtype=np.float64)
        st = self.stats
        st.measured += 1
        if self.estimate is None:
            self.reset(xy)
            return False
        if not np.all(np.isfinite(xy)) or self.hidden_by(hand_xyz):
            st.hidden += 1
            return False
        if np.linalg.norm(xy - self.estimate) <= self.gate:
            st.refined += 1
            self.estimate = self.estimate + self.smoothing * (xy - self.estimate)
            self.candidate = None
            return False
        if self.candidate is not None and np.linalg.norm(xy - self.candidate) <= self.agree:
            st.jumps += 1
            self.estimate = 0.5 * (xy + self.candidate)
            self.candidate = None
            return True
        st.outliers += 1
        self.candidate = xy
        return False


class SceneTracker:
    """The cube and the target, tracked from keypoints decision by decision (see the module docstring).
    `locate(z)` and `locate_target(z)` map keypoints (K, 3) to xy (m); `locate_target` may return None (the
    target is not seen: only the cube is tracked)."""

    def __init__(self, locate, locate_target, clear_radius: float = 0.12, gate: float = 0.02,
                 agree: float = 0.015, smoothing: float = 0.5, cube_height: float = 0.025,
                 target_height: float = 0.09):
        self.locate, self.locate_target = locate, locate_target
        kw = dict(clear_radius=clear_radius, gate=gate, agree=agree, smoothing=smoothing)
        self.cube = ObjectTrack(height=cube_height, **kw)
        self.target = ObjectTrack(height=target_height, **kw)

    def reset(self, cube_xy, target_xy=None) -> None:
        """Start from these estimates (the goal's: where the objects were seen when it was made); the counts
        go on (one tracker per episode)."""
        self.cube.reset(cube_xy)
        if target_xy is None:
            self.target.estimate = None
        else:
            self.target.reset(target_xy)

    def update(self, z, hand_xyz, cube: bool = True) -> bool:
        """Measure both in keypoints z (K, 3) with the hand's grasp frame at hand_xyz (3,) m; `cube`: whether
        the cube is still tracked (False once the fingers have closed on it). Returns whether an estimate
        changed (refined or jumped): the goal should be re-aimed."""
        before = [None if t.estimate is None else t.estimate.copy() for t in (self.cube, self.target)]
        if cube:
            self.cube.update(np.asarray(self.locate(z), dtype=np.float64), hand_xyz)
        if self.target.estimate is not None:
            seen = self.locate_target(z)
            if seen is not None:
                self.target.update(np.asarray(seen, dtype=np.float64), hand_xyz)
        after = [None if t.estimate is None else t.estimate for t in (self.cube, self.target)]
        return any(b is not None and not np.array_equal(b, a) for b, a in zip(before, after))

    def stats(self) -> dict:
        return {"cube": self.cube.stats.as_dict(), "target": self.target.stats.as_dict()}
