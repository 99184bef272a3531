"""The agent's action space (no rclpy): a 5 Hz Cartesian step of the grasp frame, turned into a joint command by
the robot's own kinematics.

An action a in [-1, 1]^5 is (dx, dy, dz, dyaw, grip): move the grasp frame (between the fingertips) by
a[:3] x `step_m` from where the joints say it is now, turn it about the vertical by a[3] x `yaw_step`, and set
each finger to (a[4] + 1) / 2 x 0.04 m (-1 closed, +1 open). The hand is kept pointing down. A damped
least-squares IK over the 7 arm joints (the redundancy pulled to the expert's rest pose) turns that into the
absolute 8-value joint command the simulator takes; it uses the URDF's kinematic chain (visirl_description.kinematics.panda_chain), i.e. what
a real robot knows about itself, never the simulator. This is the end-effector action space of panda-gym and
Meta-World; the joint-space alternative leaves a learner 8 coupled dimensions for the same motion.

`ActionSpace.from_demo(q_t, u)` reads the demonstrator's action off a recording: the step from the joints at t
to the grasp frame of the command the expert had reached at the end of the decision's 0.2 s (its 30 Hz moving
target), which is what executing that action through `command` ramps to. `CommandRamp` streams a 5 Hz decision as
the 30 Hz commands that ramp to it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from visirl_description.panda import COMMAND_LOWER, COMMAND_UPPER, FINGER_OPEN, REST_POSE

CONTROL_PER_STEP = 6
"""Control steps (30 Hz) per decision (5 Hz)."""


class CommandRamp:
    """A 5 Hz decision streamed at the 30 Hz control rate: every `per_step` control steps a new command is
    decided, and the steps in between move linearly from the previous command to it (like the expert's moving
    target), so the arm is not jerked to each new command. Shared by the in-process policies, the nodes
    (visirl_planner.step_pairing.StepPairing, mpc_node's timer mode), the reach benchmark, the expert acting in the
    end-effector action space and the dynamics bench's action probe."""

    def __init__(self, per_step: int = CONTROL_PER_STEP):
        if per_step < 1:
            raise ValueError("CommandRamp: per_step must be >= 1")
        self.per_step = per_step
        self.reset(None)

    def reset(self, command: np.ndarray | None) -> None:
        """Start an episode from the command in force (None: the first decision is applied at once)."""
        self.prev = None if command is None else np.asarray(command, dtype=np.float64).copy()
        self.ramp: list[np.ndarray] = []

    def due(self, step: int) -> bool:
        """Whether control step `step` of the episode takes a new decision."""
        return step % self.per_step == 0 or not self.ramp

    def decide(self, command: np.ndarray, ramp: bool = True) -> None:
        """The new decision; ramp=False holds it from the first step (no interpolation)."""
        command = np.asarray(command, dtype=np.float64)
        prev = command if self.prev is None or not ramp else self.prev
        self.ramp = [prev + (k + 1) / self.per_step * (command - prev) for k in range(self.per_step)]
        self.prev = command

    def command(self, step: int) -> np.ndarray:
        """The command for control step `step` (after `decide` at the last due step)."""
        return self.ramp[step % self.per_step]


@dataclass(frozen=True)
class ActionConfig:
    """The Cartesian action space of the agent (see the module docstring)."""

    step_m: float = 0.08
    """Grasp-frame step (m) per unit action per 5 Hz decision (0.4 m/s; the expert's moving target, which the
    arm lags, leads the measured hand by up to ~7 cm per decision)."""
    yaw_step: float = 0.6
    """Turn of the hand about the vertical (rad) per unit action per decision (the expert turns up to 0.55)."""
    workspace_low: tuple[float, float, float] = (0.2, -0.45, 0.015)
    """Lower corner (m) the grasp-frame target is clipped to (z: just above the ground)."""
    workspace_high: tuple[float, float, float] = (0.8, 0.45, 0.45)
    """Upper corner (m) of the grasp-frame target."""
    ik_iterations: int = 8
    """Damped least-squares iterations per command."""
    ik_damping: float = 0.05
    """Damping of the least-squares IK (larger: smoother near singularities, less exact)."""

    def __post_init__(self):
        if self.step_m <= 0 or self.yaw_step < 0:
            raise ValueError("ActionConfig: step_m must be > 0 and yaw_step >= 0")
        if any(lo >= hi for lo, hi in zip(self.workspace_low, self.workspace_high)):
            raise ValueError("ActionConfig: workspace_low must be below workspace_high in x, y and z")
        if self.ik_iterations < 1 or self.ik_damping <= 0:
            raise ValueError("ActionConfig: ik_iterations must be >= 1 and ik_damping > 0")


class ActionSpace:
    """a (5,) in [-1, 1] <-> absolute joint command (8,); see the module docstring."""

    dim = 5

    def __init__(self, cfg: ActionConfig | None = None):
        from visirl_description.kinematics import panda_chain  # torch: only when the space is built

        self.cfg = cfg or ActionConfig()
        origins, tip = panda_chain()
        self.origins = origins.numpy()
        self.tip = tip.numpy()
        self.low = np.asarray(self.cfg.workspace_low)
        self.high = np.asarray(self.cfg.workspace_high)

    def frames(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Grasp-frame position (3,), its rotation (3, 3), and every arm joint's axis (7, 3) and origin (7, 3)."""
        t = np.eye(4)
        axes, points = np.zeros((7, 3)), np.zeros((7, 3))
        for i in range(7):
            t = t @ self.origins[i]
            axes[i], points[i] = t[:3, 2], t[:3, 3]
            c, s = np.cos(q[i]), np.sin(q[i])
            t = t @ np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
        t = t @ self.tip
        return t[:3, 3], t[:3, :3], axes, points

    def grasp_position(self, q: np.ndarray) -> np.ndarray:
        return self.frames(np.asarray(q, dtype=np.float64))[0]

    def hand_yaw(self, q: np.ndarray) -> float:
        """Yaw (rad) of the grasp frame's x axis about the vertical."""
        rot = self.frames(np.asarray(q, dtype=np.float64))[1]
        return float(np.arctan2(rot[1, 0], rot[0, 0]))

    def ik(self, q: np.ndarray, target: np.ndarray, yaw: float) -> np.ndarray:
        """Joints (7,) near q with the grasp frame at `target`, pointing down, its x axis at `yaw`: damped least
        squares on position and orientation over the 7 arm joints, the redundancy pulled towards the expert's
        rest pose (visirl_description.panda.REST_POSE) in the null space."""
        q = np.asarray(q[:7], dtype=np.float64).copy()
        c, s = np.cos(yaw), np.sin(yaw)
        # grasp frame pointing down (z = -world z) with x at yaw: columns x, y, z
        goal = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])
        rest = np.asarray(REST_POSE[:7])
        lam2 = self.cfg.ik_damping ** 2
        for _ in range(self.cfg.ik_iterations):
            p, rot, axes, points = self.frames(q)
            rot_err = 0.5 * sum(np.cross(rot[:, i], goal[:, i]) for i in range(3))
            err = np.concatenate([target - p, rot_err])
            jac = np.zeros((6, 7))
            for i in range(7):
                jac[:3, i] = np.cross(axes[i], p - points[i])
                jac[3:, i] = axes[i]
            jjt = jac @ jac.T + lam2 * np.eye(6)
            pinv = jac.T @ np.linalg.inv(jjt)
            dq = pinv @ err + (np.eye(7) - pinv @ jac) @ (0.2 * (rest - q))
            q = np.clip(q + dq, COMMAND_LOWER[:7], COMMAND_UPPER[:7])
        return q

    def command(self, a: np.ndarray, q: np.ndarray) -> np.ndarray:
        """The absolute joint command (8,) of action a (5,) from joints q (9,); a is clipped to [-1, 1]."""
        a = np.clip(np.nan_to_num(np.asarray(a, dtype=np.float64)), -1.0, 1.0)
        q = np.asarray(q, dtype=np.float64)
        p = self.grasp_position(q)
        target = np.clip(p + a[:3] * self.cfg.step_m, self.low, self.high)
        q_new = self.ik(q, target, self.hand_yaw(q) + a[3] * self.cfg.yaw_step)
        finger = (a[4] + 1.0) / 2.0 * FINGER_OPEN
        return np.clip(np.concatenate([q_new, [finger]]), COMMAND_LOWER, COMMAND_UPPER)

    def from_demo(self, q_t: np.ndarray, u_next: np.ndarray) -> np.ndarray:
        """The action (5,) that takes joints q_t (9,) to the command u_next (8,), clipped to [-1, 1]."""
        q_t, u_next = np.asarray(q_t, dtype=np.float64), np.asarray(u_next, dtype=np.float64)
        d = (self.grasp_position(u_next) - self.grasp_position(q_t)) / self.cfg.step_m
        turn = (self.hand_yaw(u_next) - self.hand_yaw(q_t) + np.pi) % (2 * np.pi) - np.pi
        yaw = turn / self.cfg.yaw_step if self.cfg.yaw_step > 0 else 0.0
        grip = u_next[7] / FINGER_OPEN * 2.0 - 1.0
        return np.clip(np.concatenate([d, [yaw, grip]]), -1.0, 1.0)

    def demo_actions(self, q: np.ndarray, u: np.ndarray) -> np.ndarray:
        """(T, 5) actions of one recorded 5 Hz sequence (q (T, 9), u (T, 8)): u[t] is the command in force at the
        end of step t's interval (visirl_dynamics.data), where the ramp of step t's decision arrives."""
        return np.stack([self.from_demo(q[t], u[t]) for t in range(len(q))])
