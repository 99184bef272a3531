"""Static transforms as /tf_static carries them: a small buffer that chains them (the tf2 lookup of a static
tree; no rclpy, no tf2_ros, which PyPI does not carry).

`StaticTransforms.add(msg.transforms)` keeps each child frame's latest parent and pose; `lookup(target, source)`
gives the (4, 4) pose of frame `source` in frame `target` (tf2's lookupTransform(target, source)), or None while
the two frames are not yet connected.
"""

from __future__ import annotations

import numpy as np

from visirl_ros.convert import transform_to_matrix


class StaticTransforms:
    """Child frame -> (parent frame, (4, 4) pose of the child in the parent)."""

    def __init__(self) -> None:
        self._parents: dict[str, tuple[str, np.ndarray]] = {}

    def add(self, transforms) -> None:
        """geometry_msgs/TransformStamped messages (a TFMessage's `transforms`); MessageError for a bad one
        (nothing of that message is kept then)."""
        parsed = [(t.child_frame_id, t.header.frame_id, transform_to_matrix(t.transform)) for t in transforms]
        for child, parent, pose in parsed:
            self._parents[child] = (parent, pose)

    def _to_root(self, frame: str) -> tuple[list[str], list[np.ndarray]]:
        """Frames from `frame` up to its root, and the pose of `frame` in each of them."""
        frames, poses, pose = [frame], [np.eye(4)], np.eye(4)
        while frame in self._parents and len(frames) <= len(self._parents):
            frame, step = self._parents[frame]
            pose = step @ pose
            frames.append(frame)
            poses.append(pose)
        return frames, poses

    def lookup(self, target: str, source: str) -> np.ndarray | None:
        """(4, 4) pose of `source` in `target`, or None if no chain of transforms connects them."""
        src_frames, src_poses = self._to_root(source)
        tgt_frames, tgt_poses = self._to_root(target)
        common = next((f for f in src_frames if f in tgt_frames), None)
        if common is None:
            return None
        in_common = src_poses[src_frames.index(common)]
        target_in_common = tgt_poses[tgt_frames.index(common)]
        return np.linalg.inv(target_in_common) @ in_common
