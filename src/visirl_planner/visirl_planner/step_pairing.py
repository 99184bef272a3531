"""A lockstep simulator's steps in a robot-side node (mpc_node's sim_steps mode, agent_node), one command out each.

`StepPairing` takes the messages of one simulator step (keypoints, joint states, episode status and, where the
node reads it, the wrist image; same stamp) and answers that step's command as the in-process `KeypointPolicy`
does: a new episode (another status.episode, or step 0) resets the node's controller and starts the ramp from
the measured joints; every `per_step` steps the controller decides a command from that step's keypoints and
joints and those of the last decision, and the steps in between ramp to it (`CommandRamp`).
`send_command` publishes a command within the joint limits, or logs a non-finite one and sends nothing.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from std_msgs.msg import Float64MultiArray

from visirl_description.panda import COMMAND_LOWER, COMMAND_UPPER, JOINT_NAMES
from visirl_description.actions import CommandRamp
from visirl_ros.convert import MessageError, image_msg_to_rgb, joint_state_to_arrays, msg_to_observed


class StepPairing:
    """See the module docstring. reset(kp, q) starts the controller's episode; decide(kp, q, q_prev, decision,
    wrist) -> command (8,), where decision counts the 5 Hz steps of the episode and wrist is the wrist image
    (None without one). A step whose messages do not decode is reported to `bad` (a LogOnce) and dropped."""

    def __init__(self, per_step: int, k: int, bad: Callable[..., None], reset: Callable[[np.ndarray, np.ndarray], None],
                 decide: Callable[..., np.ndarray], points: bool = False):
        self.ramp = CommandRamp(per_step)
        self.k, self.bad, self.reset, self.decide = k, bad, reset, decide
        self.points = points  # decide from the messages' 3D keypoints (a controller of 3D keypoints)
        self.episode: int | None = None
        self.q_decided: np.ndarray | None = None  # the joints at the last decision

    def __call__(self, kp_msg, js_msg, status, wrist_msg=None) -> np.ndarray | None:
        """The command of the step these messages are of (None: they did not decode, the step is dropped)."""
        try:
            kp = msg_to_observed(kp_msg, expected_k=self.k, points=self.points)
            q = joint_state_to_arrays(js_msg, JOINT_NAMES).position
            wrist = None if wrist_msg is None else image_msg_to_rgb(wrist_msg)
        except MessageError as exc:
            self.bad(exc.kind, f"dropped a step: {exc}")
            return None
        return self.command(int(status.episode), int(status.step), kp, q, wrist)

    def command(self, episode: int, step: int, kp: np.ndarray, q: np.ndarray, wrist=None) -> np.ndarray:
        """The command of control step `step` of `episode`, from its keypoints kp (K, 3) and joints q (9,)."""
        if episode != self.episode or step == 0:
            self.episode = episode
            self.reset(kp, q)
            self.ramp.reset(q[:8])
            self.q_decided = q.copy()
        if self.ramp.due(step):
            cmd = self.decide(kp, q, self.q_decided, step // self.ramp.per_step, wrist)
            self.q_decided = q.copy()
            self.ramp.decide(cmd)
        return self.ramp.command(step)


def send_command(pub, cmd: np.ndarray, bad: Callable[..., None], source: str) -> np.ndarray | None:
    """Publish `cmd` (8,) on the /joint_commands publisher `pub`, clamped to the joint limits, and return it; a
    non-finite command is not sent (None) but logged to `bad` as `source`'s."""
    cmd = np.clip(np.asarray(cmd, dtype=np.float64), COMMAND_LOWER, COMMAND_UPPER)
    if not np.all(np.isfinite(cmd)):
        bad("command", f"{source} produced a non-finite command: not sent", level="error")
        return None
    pub.publish(Float64MultiArray(data=cmd.tolist()))
    return cmd
