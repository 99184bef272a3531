"""Seeing at every decision (no rclpy): where the cube and the target are, re-estimated from each frame's keypoints.

A cost that can locate the objects in one frame (task_frame: `locate`, `locate_target`) gives one measurement
per object per decision. The hand hides them: a keypoint on an object is close to it while the hand is far,
and several cm off once the hand covers it (the measurements: `docs/experiments/2026-12-16-seeing.md`). So
each object is tracked with the gating a real robot would use:

- **visibility gate**: a measurement counts only while the grasp frame (forward kinematics of the measured
  joints: proprioception, not vision) is more than a clear radius (MpcConfig.track_clear_radius for the cube,
  track_target_clear_radius for the target) from the object's current estimate; closer,
  the estimate is *held* (the object is taken not to move while the hand covers it) and the decision counts as
  hidden;
- **innovation gate**: a visible measurement within `gate` of the estimate refines it (exponential smoothing
  with weight `smoothing`: averaging the noise of several frames);
- **confirmed jumps**: a visible measurement farther than `gate` is a candidate; the object has *moved* when
  the next visible measurement agrees with it within `agree` (two frames, 0.2 s apart), and the estimate jumps
  there. A single outlier (a keypoint that slipped for one frame) is dropped.

The cube is tracked until the fingers close on it (then it moves with the hand); the target throughout, but by
default as an object that stays put (MpcConfig.track_target_moves): its keypoint is covered by the arm as well
as the hand, and two agreeing wrong frames would move its estimate.

With a wrist camera (SimConfig.wrist_camera) the cube's **yaw** (mod 90 deg) is tracked too, until the grasp:
each wrist image that shows the whole cube (visirl_perception.wrist_cube) gives a measurement, smoothed on the circle
of 4 x yaw (a square's yaw is defined mod 90 deg); the hand does not hide the cube from its own camera.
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
    moves: bool = True
    """Whether confirmed jumps are accepted (False: the object is taken to stay put; far measurements are all
    dropped, near ones refine it)."""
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

    def update(self, xy, hand_xyz, seen_by_hand: bool = False) -> bool:
        """One decision's measurement; True when the estimate jumped (a confirmed move). seen_by_hand: it comes
        from the wrist camera, which the hand does not hide (no visibility gate)."""
        xy = np.asarray(xy, dtype=np.float64)
        st = self.stats
        st.measured += 1
        if self.estimate is None:
            self.reset(xy)
            return False
        if not np.all(np.isfinite(xy)) or (not seen_by_hand and self.hidden_by(hand_xyz)):
            st.hidden += 1
            return False
        if np.linalg.norm(xy - self.estimate) <= self.gate:
            st.refined += 1
            self.estimate = self.estimate + self.smoothing * (xy - self.estimate)
            self.candidate = None
            return False
        if self.moves and self.candidate is not None and np.linalg.norm(xy - self.candidate) <= self.agree:
            st.jumps += 1
            self.estimate = 0.5 * (xy + self.candidate)
            self.candidate = None
            return True
        st.outliers += 1
        self.candidate = xy
        return False


@dataclass
class YawTrack:
    """The cube's yaw (rad, in [-pi/4, pi/4)), smoothed as the angle of a unit vector at 4 x yaw."""

    smoothing: float
    vector: complex | None = None
    stats: TrackStats = field(default_factory=TrackStats)

    @property
    def estimate(self) -> float | None:
        return None if self.vector is None else float(np.angle(self.vector) / 4)

    def update(self, yaw: float | None) -> bool:
        """One measurement (None: the cube not seen whole); True when the estimate changed."""
        st = self.stats
        st.measured += 1
        if yaw is None or not np.isfinite(yaw):
            st.hidden += 1
            return False
        z = complex(np.exp(4j * yaw))
        if self.vector is None:
            self.vector = z
            st.jumps += 1
        else:
            v = (1 - self.smoothing) * self.vector + self.smoothing * z
            self.vector = v / abs(v) if abs(v) > 1e-9 else z
            st.refined += 1
        return True


class SceneTracker:
    """The cube and the target, tracked from keypoints decision by decision (see the module docstring).
    `locate(z)` and `locate_target(z)` map keypoints (K, 3) to xy (m); `locate_target` may return None (the
    target is not seen: only the cube is tracked)."""

    def __init__(self, locate, locate_target, clear_radius: float = 0.15, gate: float = 0.02,
                 agree: float = 0.015, smoothing: float = 0.5, cube_height: float = 0.025,
                 target_height: float = 0.09, target_clear_radius: float = 0.2, target_moves: bool = False):
        self.locate, self.locate_target = locate, locate_target
        kw = dict(gate=gate, agree=agree, smoothing=smoothing)
        self.cube = ObjectTrack(clear_radius=clear_radius, height=cube_height, **kw)
        self.target = ObjectTrack(clear_radius=target_clear_radius, height=target_height, moves=target_moves, **kw)
        self.yaw = YawTrack(smoothing)
        self.wrist_fixes = 0  # decisions whose cube measurement came from the wrist camera

    def reset(self, cube_xy, target_xy=None) -> None:
        """Start from these estimates (the goal's: where the objects were seen when it was made); the counts
        go on (one tracker per episode)."""
        self.cube.reset(cube_xy)
        self.yaw.vector = None
        if target_xy is None:
            self.target.estimate = None
        else:
            self.target.reset(target_xy)

    def update(self, z, hand_xyz, cube: bool = True, yaw: float | None = None, wrist: bool = False,
               wrist_xy=None) -> bool:
        """Measure both in keypoints z (K, 3) with the hand's grasp frame at hand_xyz (3,) m; `cube`: whether
        the cube is still tracked (False once the fingers have closed on it); `wrist`: a wrist image came with
        this decision, `yaw` is the cube's yaw seen in it and `wrist_xy` its position (None: not seen whole).
        The wrist camera's position, where there is one, is the cube's measurement instead of the keypoints'.
        Returns whether an estimate changed (refined or jumped): the goal should be re-aimed."""
        before = [None if t.estimate is None else t.estimate.copy() for t in (self.cube, self.target)]
        changed = False
        if cube:
            if wrist_xy is not None:
                self.wrist_fixes += 1
                self.cube.update(np.asarray(wrist_xy, dtype=np.float64), hand_xyz, seen_by_hand=True)
            else:
                self.cube.update(np.asarray(self.locate(z), dtype=np.float64), hand_xyz)
            if wrist:
                changed = self.yaw.update(yaw)
        if self.target.estimate is not None:
            seen = self.locate_target(z)
            if seen is not None:
                self.target.update(np.asarray(seen, dtype=np.float64), hand_xyz)
        after = [None if t.estimate is None else t.estimate for t in (self.cube, self.target)]
        return changed or any(b is not None and not np.array_equal(b, a) for b, a in zip(before, after))

    def stats(self) -> dict:
        return {"cube": {**self.cube.stats.as_dict(), "from_wrist": self.wrist_fixes},
                "target": self.target.stats.as_dict(), "yaw": self.yaw.stats.as_dict()}
