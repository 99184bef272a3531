"""The learned baselines as policies (visirl_planner.policy_interface interface): behaviour cloning and demo replay."""

from __future__ import annotations

import numpy as np
import torch

from visirl_planner.policy_interface import KeypointPolicy
from visirl_description.panda import COMMAND_LOWER, COMMAND_UPPER


class BcPolicyRunner(KeypointPolicy):
    """Behaviour cloning: the command is the joints plus the relative command the BC network predicts."""

    name = "bc"

    def __init__(self, detector, bc):
        super().__init__(detector)
        self.bc = bc

    def decide(self, z, q, q_prev):
        t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)[None]  # noqa: E731
        with torch.no_grad():
            du = self.bc(t(z), t(q), t(q_prev))[0].numpy()
        return np.clip(q[:8] + du, COMMAND_LOWER, COMMAND_UPPER)


class ReplayPolicy(KeypointPolicy):
    """Conditioned demo replay: a command trajectory regressed on the first image's keypoints, open loop."""

    name = "replay"

    def __init__(self, detector, replay):
        super().__init__(detector)
        self.replay = replay

    def reset(self, obs) -> None:
        super().reset(obs)
        self.plan = self.replay.commands(self.keypoints(obs.rgb))
        self.k = 0

    def decide(self, z, q, q_prev):
        cmd = self.plan[min(self.k, len(self.plan) - 1)]
        self.k += 1
        return np.clip(cmd, COMMAND_LOWER, COMMAND_UPPER)
