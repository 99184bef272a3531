"""Costs over predicted keypoint-space trajectories (torch, no rclpy).

Interface (the one IRL learns): `cost(traj, goal) -> scalar`, differentiable in the trajectory and in the
cost's own parameters (its nn.Parameters, psi). Costs are registered by name (`make_cost(name, ...)`).

Shapes: a `Trajectory` holds the planned rollout of B candidates over T steps, index 0 being the current
state; a `Goal` holds what the cost compares against (target keypoints per step, possibly one step only).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from torch import nn


@dataclass
class Trajectory:
    z: torch.Tensor  # (B, T+1, K, 3) keypoints px, index 0 = now
    q: torch.Tensor  # (B, T+1, 9) joints
    du: torch.Tensor  # (B, T, 8) relative commands
    image_size: int = 64


@dataclass
class Goal:
    """Target keypoints: (T_g, K, 3) px, optionally joints (T_g, 9); a goal shorter than the plan repeats
    its last step."""

    z: torch.Tensor
    q: torch.Tensor | None = None

    def __post_init__(self) -> None:
        self.z = torch.as_tensor(self.z, dtype=torch.float32)
        if self.z.ndim != 3 or self.z.shape[-1] != 3 or len(self.z) == 0:
            raise ValueError(f"Goal: keypoints must be (T, K, 3), got {tuple(self.z.shape)}")
        if self.q is not None:
            self.q = torch.as_tensor(self.q, dtype=torch.float32)
            if self.q.shape != (len(self.z), 9):
                raise ValueError(f"Goal: joints must be ({len(self.z)}, 9), got {tuple(self.q.shape)}")
        self._cache: dict[tuple[str, int], torch.Tensor] = {}

    def _steps(self, name: str, x: torch.Tensor, steps: int) -> torch.Tensor:
        if (name, steps) not in self._cache:
            self._cache[name, steps] = x[torch.clamp(torch.arange(steps), max=len(x) - 1)]
        return self._cache[name, steps]

    def per_step(self, steps: int) -> torch.Tensor:
        """(steps, K, 3) targets for plan steps 1..steps (the goal's step t is plan step t)."""
        return self._steps("z", self.z, steps)

    def joints_per_step(self, steps: int) -> torch.Tensor:
        if self.q is None:
            raise ValueError("Goal: this goal has no joints")
        return self._steps("q", self.q, steps)

    def from_step(self, t: int) -> "Goal":
        """The goal as seen from step t (its steps t+1, t+2, ...)."""
        if len(self.z) == 1:
            return self
        i = min(t + 1, len(self.z) - 1)
        return Goal(self.z[i:], None if self.q is None else self.q[i:])

    @staticmethod
    def relative(demo_z: torch.Tensor, current_z0: torch.Tensor) -> "Goal":
        """The paper's relative demo: demo keypoints shifted so that the demo starts where we are now."""
        shift = current_z0[..., :2] - demo_z[0, :, :2]
        out = demo_z.clone()
        out[..., :2] = out[..., :2] + shift
        return Goal(out)


COSTS: dict[str, Callable[..., "Cost"]] = {}


def register_cost(name: str):
    def deco(cls):
        COSTS[name] = cls
        cls.name = name
        return cls

    return deco


def make_cost(name: str, **kwargs) -> "Cost":
    if name not in COSTS:
        raise ValueError(f"unknown cost {name!r} (known: {', '.join(sorted(COSTS))})")
    return COSTS[name](**kwargs)


class Cost(nn.Module):
    name = "cost"

    def forward(self, traj: Trajectory, goal: Goal) -> torch.Tensor:  # pragma: no cover - interface
        raise NotImplementedError

    def per_candidate(self, traj: Trajectory, goal: Goal) -> torch.Tensor:
        """(B,) cost of each candidate (what sampling planners rank); forward() is their sum."""
        raise NotImplementedError

    def trajectory_grad(self, traj: Trajectory, goal: Goal):
        """(d/dz, d/dq, d/ddu) of forward() (None where zero), for planners that skip autograd. Default:
        autograd on leaf copies; costs may override it with the closed form."""
        z, q, du = (t.detach().requires_grad_(True) for t in (traj.z, traj.q, traj.du))
        return torch.autograd.grad(self(Trajectory(z, q, du, traj.image_size), goal), (z, q, du), allow_unused=True)


@register_cost("keypoint_goal")
class KeypointGoalCost(Cost):
    """Hand-written: squared image distance of the keypoints to the goal's, normalised by the image side,
    weighted per keypoint, summed over the plan with `terminal_weight` on the last step, plus a small
    penalty on the commands and, with `joint_weight` > 0 and a goal with joints, the squared distance of the
    arm joints (rad) to the goal's. Not learned (its weights are buffers)."""

    def __init__(self, num_keypoints: int, keypoint_weights=None, terminal_weight: float = 5.0,
                 action_weight: float = 1e-3, joint_weight: float = 0.0):
        super().__init__()
        w = torch.ones(num_keypoints) if keypoint_weights is None else torch.as_tensor(keypoint_weights).float()
        if w.shape != (num_keypoints,):
            raise ValueError(f"keypoint_weights needs {num_keypoints} values, got {tuple(w.shape)}")
        self.register_buffer("keypoint_weights", w)
        self.terminal_weight = float(terminal_weight)
        self.action_weight = float(action_weight)
        self.joint_weight = float(joint_weight)
        self._weights: dict = {}

    def time_weights(self, steps: int) -> torch.Tensor:
        """(steps,) weight of each plan step: 1, ..., 1, terminal_weight."""
        if steps not in self._weights:
            time_w = torch.ones(steps)
            time_w[-1] = self.terminal_weight
            self._weights[steps] = time_w
        return self._weights[steps]

    def step_weights(self, steps: int, image_size: int) -> torch.Tensor:
        """(steps, K) weight of each keypoint's squared px distance at each plan step."""
        key = (steps, image_size)
        if key not in self._weights:
            self._weights[key] = self.time_weights(steps)[:, None] * self.keypoint_weights[None] / image_size ** 2
        return self._weights[key]

    def per_candidate(self, traj: Trajectory, goal: Goal) -> torch.Tensor:
        steps = traj.z.shape[1] - 1
        d = (traj.z[:, 1:, :, :2] - goal.per_step(steps)[:, :, :2]).pow(2).sum(-1)  # (B, T, K)
        w = self.step_weights(steps, traj.image_size)
        c = (d * w).sum((-1, -2)) + self.action_weight * traj.du.pow(2).sum((-1, -2))
        if self.joint_weight:
            dq = (traj.q[:, 1:, :7] - goal.joints_per_step(steps)[:, :7]).pow(2).sum(-1)
            c = c + self.joint_weight * (dq * self.time_weights(steps)).sum(-1)
        return c

    def forward(self, traj: Trajectory, goal: Goal) -> torch.Tensor:
        return self.per_candidate(traj, goal).sum()

    def trajectory_grad(self, traj: Trajectory, goal: Goal):
        """Closed form of the gradient (checked against autograd in the tests)."""
        steps = traj.z.shape[1] - 1
        w = self.step_weights(steps, traj.image_size)  # (T, K)
        gz = torch.zeros_like(traj.z)
        gz[:, 1:, :, :2] = 2 * (traj.z[:, 1:, :, :2] - goal.per_step(steps)[:, :, :2]) * w[None, :, :, None]
        gq = None
        if self.joint_weight:
            gq = torch.zeros_like(traj.q)
            gq[:, 1:, :7] = 2 * self.joint_weight * (traj.q[:, 1:, :7] - goal.joints_per_step(steps)[:, :7]) \
                * self.time_weights(steps)[None, :, None]
        return gz, gq, 2 * self.action_weight * traj.du
