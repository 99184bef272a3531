"""Receding-horizon MPC under a (learned) cost as a policy (visirl_planner.policy_interface)."""

from __future__ import annotations

import numpy as np
import torch

from visirl_planner.policy_interface import KeypointPolicy


class MpcPolicy(KeypointPolicy):
    """Receding-horizon MPC under a (learned) cost; the goal is the cost's `episode_goal` from the first image
    (for the paper's costs the relative demo nearest in keypoints)."""

    def __init__(self, name: str, detector, dynamics, cost, demos_z: torch.Tensor, mpc_cfg,
                 demos_q: torch.Tensor | None = None, demos_u: torch.Tensor | None = None, camera=None):
        from visirl_planner.mpc import MpcController

        if getattr(dynamics.cfg, "state", "image") == "points" and camera is None:
            raise ValueError(f"{name}: the dynamics predicts 3D keypoints: give the RGB-D camera's calibration")
        super().__init__(detector, camera)
        self.name = name
        self.demos_z = demos_z  # (D, T, K, 3)
        self.demos_q = demos_q  # (D, T, 9)
        self.demos_u = demos_u  # (D, T, 8) the demonstrator's commands
        self.cost = cost
        self.ctrl = MpcController(dynamics, cost, mpc_cfg)
        self._warned_wrist = False  # the missing-wrist-camera warning is given once

    def reset(self, obs) -> None:
        super().reset(obs)
        self.ctrl.reset(self.goal_from(self.observed_keypoints(obs)), regoal=self.goal_from)

    def goal_from(self, z: np.ndarray):
        """The cost's episode goal from keypoints z (K, 3) seen now (at the start, or back there for a retry)."""
        return self.cost.episode_goal(self.demos_z, self.demos_q, torch.as_tensor(z, dtype=torch.float32),
                                      self.demos_u)

    def decide(self, z, q, q_prev):
        wrist = getattr(self, "wrist", None)
        if wrist is None and self.ctrl.cfg.uses_wrist and not self._warned_wrist:
            import warnings

            self._warned_wrist = True
            warnings.warn(f"{self.name}: the MPC reads a wrist camera (MpcConfig.uses_wrist) but the observations "
                          "have no wrist image: render one (SimConfig.wrist_camera); planning without it",
                          RuntimeWarning, stacklevel=2)
        return self.ctrl.act(z, q, q_prev=q_prev, wrist=wrist)

    def episode_stats(self) -> dict:
        """What the episode's tracker did (MpcConfig.track; visirl_planner.tracking), {} without it."""
        return self.ctrl.track_stats()
