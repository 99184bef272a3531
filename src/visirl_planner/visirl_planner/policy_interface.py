"""The policy interface (no rclpy): what every controller sees and answers, in process and through the graph.

`Policy.reset(obs)` starts an episode and `Policy.act(obs) -> command` answers each 30 Hz control step, where
`obs` (visirl_sim.panda_env.Observation) holds only what a real robot has: the camera image(s) `rgb`, the joint
state (`joint_position`, `joint_velocity`, `joint_effort`), the control step `step`, and `last_command`, the
joint command in force. No learned policy is handed the simulator: a test runs every registered one against an
environment that raises on any access while the policy runs.

The scripted expert (the demonstrator) needs the object poses. It gets them through its own, separately named
interface, `PrivilegedPolicy.reset_privileged(obs, scene, seed)`, which evaluation calls only for subclasses of
`PrivilegedPolicy`, and only at the start of an episode.

`KeypointPolicy` is the common shape of the learned policies: every 0.2 s (5 Hz) it runs the keypoint detector on
the image and decides a command from keypoints and joints (`decide`); the 30 Hz steps in between ramp to it
(`CommandRamp`). `visirl_planner.mpc_policy.MpcPolicy` is one.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from visirl_description.actions import CONTROL_PER_STEP, CommandRamp


class Policy:
    """See the module docstring."""

    name = "policy"

    def reset(self, obs) -> None:
        """A new episode starts; `obs` is its first observation."""

    def act(self, obs) -> np.ndarray | None:
        """The command (8,) for this control step (None: keep the last one)."""
        raise NotImplementedError


class PrivilegedPolicy(Policy):
    """A policy that is also told the scene's ground truth when an episode starts: the scripted expert only."""

    def reset_privileged(self, obs, scene, seed: int) -> None:
        """Instead of `reset`: `scene` is the simulator's Privileged state (object poses), `seed` the episode's."""
        raise NotImplementedError


class KeypointPolicy(Policy):
    """A policy that decides every 0.2 s from keypoints and joints, ramping the 30 Hz commands in between."""

    def __init__(self, detector, camera=None):
        self.detector = detector
        self.camera = camera
        """The RGB-D camera's calibration (visirl_description.cameras.PinholeCamera) for a policy that decides from
        3D keypoints: each image keypoint is lifted with the observation's depth image (None: image keypoints)."""
        self.plan_ms: list[float] = []

    @property
    def needs_depth(self) -> bool:
        """Whether the observations must carry the depth image (SimConfig.render_depth)."""
        return self.camera is not None

    def keypoints(self, rgb) -> np.ndarray:
        """(K, 3) keypoints (x px, y px, intensity) of one camera image."""
        from visirl_perception.keypoint_net import images_to_tensor

        with torch.no_grad():
            return self.detector(images_to_tensor(rgb))[0].numpy()

    def observed_keypoints(self, obs) -> np.ndarray:
        """(K, 3) what the policy decides from: the image keypoints, or with `camera` those lifted into the base
        frame (m) with the observation's depth image (visirl_perception.keypoints_3d)."""
        z = self.keypoints(obs.rgb)
        if self.camera is None:
            return z
        from visirl_perception.keypoints_3d import lift_keypoints

        if getattr(obs, "depth", None) is None:
            raise RuntimeError(f"{self.name}: decides from 3D keypoints but the observation has no depth image "
                               "(render one: SimConfig.render_depth)")
        return lift_keypoints(z, obs.depth, self.camera)

    def reset(self, obs) -> None:
        self.step = 0
        self.q_prev = obs.joint_position.copy()
        self.ramp = CommandRamp(CONTROL_PER_STEP)
        self.ramp.reset(obs.last_command)
        self.plan_ms = []

    def decide(self, z, q, q_prev) -> np.ndarray:
        """The absolute command (8,) from keypoints z (K, 3), joints q (9,) and those of one decision ago."""
        raise NotImplementedError

    def act(self, obs):
        if self.ramp.due(self.step):
            self.wrist = getattr(obs, "wrist_rgb", None)  # the wrist camera's image, where there is one
            _ = obs.rgb  # read before the clock starts: a lazy observation renders the camera here (the sim's time)
            if self.camera is not None:
                _ = obs.depth
            t0 = time.perf_counter()
            cmd = self.decide(self.observed_keypoints(obs), obs.joint_position, self.q_prev)
            self.plan_ms.append(1000 * (time.perf_counter() - t0))
            self.q_prev = obs.joint_position.copy()
            self.ramp.decide(cmd)
        self.step += 1
        return self.ramp.command(self.step - 1)
