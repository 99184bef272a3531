"""Costs over predicted keypoint-space trajectories (torch, no rclpy).

Interface (the one IRL learns): `cost(traj, goal) -> scalar`, differentiable in the trajectory and in the
cost's own parameters (its nn.Parameters, psi). Costs are registered by name (`make_cost(name, ...)`).

Shapes: a `Trajectory` holds the planned rollout of B candidates over T steps, index 0 being the current
state; a `Goal` holds what the cost compares against (target keypoints per step, possibly one step only).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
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
    """Target keypoints per step: (T_g, K, 3) px, or (B, T_g, K, 3) for one goal per candidate (IRL batches
    demos); optionally joints (T_g, 9) / (B, T_g, 9). A goal shorter than the plan repeats its last step."""

    z: torch.Tensor
    q: torch.Tensor | None = None
    t0: int = 0
    """Episode step of the plan's step 0 (time-dependent costs index their weights by episode step)."""
    total: int = 0
    """Episode length in 5 Hz steps that time-dependent costs normalise time by (0: the plan's length)."""
    grip: torch.Tensor | None = None
    """Optional grasp-frame targets per step (T_g, 4) / (B, T_g, 4): x, y, z (m, robot base frame) and finger
    opening (m), for costs that score the plan's joints through forward kinematics (`task_frame`)."""
    gates: tuple[int, ...] = ()
    """Rows a controller should not plan past before the robot has arrived there (see `Cost.hold`): e.g. the
    grasp, where the fingers close, and the release. Empty: a purely time-indexed goal."""
    yaw: torch.Tensor | None = None
    """Optional hand-yaw targets per step (T_g,) rad, NaN where free: task_frame aligns the fingers with the
    cube's seen yaw (mod 90 deg) until the grasp (MpcConfig.grasp_yaw_weight)."""
    yaw_weight: float = 0.0
    """Weight of the yaw term where `yaw` is set."""
    aim: dict | None = None
    """What a goal that can be re-aimed was built from (task_frame: the demonstration and where the cube and
    the target were seen), for `Cost.aim` when a controller sees them move (MpcConfig.track). Not carried
    into `head` / `from_step` views."""

    def __post_init__(self) -> None:
        self.z = torch.as_tensor(self.z)
        if not self.z.is_floating_point():
            self.z = self.z.float()
        if self.z.ndim not in (3, 4) or self.z.shape[-1] != 3 or self.z.shape[-3] == 0:
            raise ValueError(f"Goal: keypoints must be (T, K, 3) or (B, T, K, 3), got {tuple(self.z.shape)}")
        if self.q is not None:
            self.q = torch.as_tensor(self.q).to(self.z.dtype)
            if self.q.shape != (*self.z.shape[:-2], 9):
                raise ValueError(f"Goal: joints must be {(*self.z.shape[:-2], 9)}, got {tuple(self.q.shape)}")
        if self.grip is not None:
            self.grip = torch.as_tensor(self.grip).to(self.z.dtype)
            if self.grip.shape != (*self.z.shape[:-2], 4):
                raise ValueError(f"Goal: grip targets must be {(*self.z.shape[:-2], 4)}, got {tuple(self.grip.shape)}")
        if self.yaw is not None:
            self.yaw = torch.as_tensor(self.yaw).to(self.z.dtype)
            if self.yaw.shape != self.z.shape[:-2]:
                raise ValueError(f"Goal: yaw targets must be {tuple(self.z.shape[:-2])}, got {tuple(self.yaw.shape)}")
        self._cache: dict[tuple[str, int], torch.Tensor] = {}

    @property
    def steps(self) -> int:
        return self.z.shape[-3]

    def _steps(self, name: str, x: torch.Tensor, steps: int, axis: int) -> torch.Tensor:
        if (name, steps) not in self._cache:
            idx = torch.clamp(torch.arange(steps), max=self.steps - 1)
            self._cache[name, steps] = x.index_select(x.ndim + axis, idx)
        return self._cache[name, steps]

    def per_step(self, steps: int) -> torch.Tensor:
        """(steps, K, 3) (or (B, steps, K, 3)) targets for plan steps 1..steps (goal step t is plan step t)."""
        return self._steps("z", self.z, steps, -3)

    def joints_per_step(self, steps: int) -> torch.Tensor:
        if self.q is None:
            raise ValueError("Goal: this goal has no joints")
        return self._steps("q", self.q, steps, -2)

    def grip_per_step(self, steps: int) -> torch.Tensor:
        """(steps, 4) (or (B, steps, 4)) grasp-frame targets for plan steps 1..steps."""
        if self.grip is None:
            raise ValueError("Goal: this goal has no grasp-frame targets (the task_frame cost needs them)")
        return self._steps("grip", self.grip, steps, -2)

    def yaw_per_step(self, steps: int) -> torch.Tensor:
        """(steps,) hand-yaw targets for plan steps 1..steps (NaN: free)."""
        return self._steps("yaw", self.yaw[..., None], steps, -2)[..., 0]

    def head(self, rows: int) -> "Goal":
        """The goal's first `rows` rows (a goal shorter than the plan repeats its last row: wait there)."""
        cut = lambda x: None if x is None else x[..., :rows, :]  # noqa: E731
        yaw = None if self.yaw is None else self.yaw[..., :rows]
        return Goal(self.z[..., :rows, :, :], cut(self.q), self.t0, self.total, cut(self.grip),
                    tuple(g for g in self.gates if g < rows), yaw, self.yaw_weight)

    def final(self) -> torch.Tensor:
        """The last step's keypoints: (K, 3) or (B, K, 3)."""
        return self.z[..., -1, :, :]

    def from_step(self, t: int) -> "Goal":
        """The goal as seen from step t (its steps t+1, t+2, ...)."""
        if self.steps == 1:
            return Goal(self.z, self.q, self.t0 + t, self.total, self.grip, yaw=self.yaw, yaw_weight=self.yaw_weight)
        i = min(t + 1, self.steps - 1)
        cut = lambda x: None if x is None else x[..., i:, :]  # noqa: E731
        yaw = None if self.yaw is None else self.yaw[..., i:]
        return Goal(self.z[..., i:, :, :], cut(self.q), self.t0 + t, self.total, cut(self.grip), yaw=yaw,
                    yaw_weight=self.yaw_weight)

    def step_index(self, steps: int) -> tuple[torch.Tensor, int]:
        """(episode step of each plan step 1..steps, minus one: 0-based), and the normalising length."""
        return torch.arange(steps) + self.t0, self.total or (self.t0 + steps)

    @staticmethod
    def relative(demo_z: torch.Tensor, current_z0: torch.Tensor) -> "Goal":
        """The paper's relative demo: demo keypoints shifted so that the demo starts where we are now."""
        shift = current_z0[..., None, :, :2] - demo_z[..., :1, :, :2]
        out = demo_z.clone()
        out[..., :2] = out[..., :2] + shift
        return Goal(out)

    @staticmethod
    def nearest_relative(demos_z: torch.Tensor, current_z0: torch.Tensor) -> tuple["Goal", int]:
        """What a policy plans towards at the start of an episode: of the demonstrations (D, T, K, 3), the one
        whose first keypoints are nearest (x, y) to the current ones (K, 3), shifted to start there (relative
        demo). Goal step t is the demo's step t + 1, compared with plan step 1 of the replan at episode step t
        (as in IRL training); a one-step goal is a fixed target. Returns (goal, index of the demo)."""
        demos_z = torch.as_tensor(demos_z, dtype=torch.float32)
        current_z0 = torch.as_tensor(current_z0, dtype=torch.float32)
        nearest = int(((demos_z[:, 0, :, :2] - current_z0[None, :, :2]) ** 2).sum((1, 2)).argmin())
        return Goal.from_demo(Goal.relative(demos_z[nearest], current_z0).z), nearest

    @staticmethod
    def from_demo(demo_z: torch.Tensor) -> "Goal":
        """A demonstration's keypoints (T, K, 3) as a goal from its start: goal step t is demo step t + 1, time
        normalised by the demo's length; a one-step demo is a fixed target."""
        total = demo_z.shape[0] - 1
        return Goal(demo_z[1:], None, 0, total) if total else Goal(demo_z)


COSTS: dict[str, Callable[..., "Cost"]] = {}


def keypoint_space(cost) -> bool:
    """Whether a cost is visual MPC in the paper's sense: it scores predicted keypoints and uses no forward
    kinematics (its `scores` declaration, checked by the tests)."""
    scores = getattr(cost, "scores", ())
    return "keypoints" in scores and "forward_kinematics" not in scores


def register_cost(name: str):
    def deco(cls):
        COSTS[name] = cls
        cls.name = name
        return cls

    return deco


class Cost(nn.Module):
    name = "cost"
    uses_keypoints = True
    """Whether the cost reads the planned keypoints (a run-time planner rolling joints out as commanded skips
    the model where it does not)."""
    scores: tuple[str, ...] = ("keypoints",)
    """What the cost reads of a planned trajectory and the robot: 'keypoints' (predicted image keypoints),
    'joints' (predicted or commanded joint states), 'forward_kinematics' (the robot's kinematic model). A
    keypoint-space cost (`keypoint_space`) reads keypoints and no kinematics; a test checks the declaration
    by running the cost with the kinematics disabled."""

    def prepare(self, demos_z: torch.Tensor, demos_q: torch.Tensor, image_size: int, calibration=None) -> None:
        """Called once before IRL with the (padded) demonstrations (D, T, K, 3) px / (D, T, 9): costs that take
        fixed quantities from them (targets, a cube locator) set them here; `calibration`: further episodes
        (a `visirl_learning.irl.DemoBatch`, e.g. exploration data) for such quantities. Default: nothing."""

    def demo_goal(self, demos_z: torch.Tensor, demos_q: torch.Tensor, demos_u: torch.Tensor | None = None) -> Goal:
        """What IRL plans each demonstration against (relative demos: itself, from its first step on);
        demos_u: the demonstrator's commands (D, T, 8), for costs that score commanded joints."""
        return Goal(demos_z[:, 1:], total=demos_z.shape[1] - 1)

    def episode_goal(self, demos_z: torch.Tensor, demos_q: torch.Tensor, z0: torch.Tensor,
                     demos_u: torch.Tensor | None = None) -> Goal:
        """What a policy plans towards from the first keypoints z0 (K, 3) of an episode: by default the
        paper's relative demo nearest in keypoints (`Goal.nearest_relative`)."""
        return Goal.nearest_relative(demos_z, z0)[0]

    def hold(self, goal: Goal, step: int, q: np.ndarray, tolerance: float, z=None) -> int | None:
        """Phase stopping: when moving the goal on to `step` would plan past one of its `gates` that the
        measured joints q (9,) (or, for a cost that looks, the keypoints z (K, 3) seen now) have not reached
        (within `tolerance`, in the cost's own measure), that gate's row (the controller then waits there);
        else None. Default: never (a time-indexed goal)."""
        return None

    def failed(self, goal: Goal, step: int, q: np.ndarray) -> bool:
        """Whether the measured joints q (9,) at goal step `step` show that the attempt has failed (e.g. the
        fingers closed on nothing), so that the controller may go back and try again. Default: never."""
        return False

    def home_goal(self, goal: Goal, q_start: np.ndarray) -> Goal | None:
        """A one-row goal back to where the episode of `goal` started (joints q_start), for a retry; None: no
        retries."""
        return None

    def forward(self, traj: Trajectory, goal: Goal) -> torch.Tensor:  # pragma: no cover - interface
        raise NotImplementedError

    def per_candidate(self, traj: Trajectory, goal: Goal) -> torch.Tensor:
        """(B,) cost of each candidate (what sampling planners rank); forward() is their sum."""
        raise NotImplementedError

    def trajectory_grad(self, traj: Trajectory, goal: Goal):
        """(d/dz, d/dq, d/ddu) of forward() (None where zero), for planners that skip autograd. Default:
        autograd on leaf copies; costs may override it with the closed form."""
        with torch.enable_grad():
            z, q, du = (t.detach().requires_grad_(True) for t in (traj.z, traj.q, traj.du))
            return torch.autograd.grad(self(Trajectory(z, q, du, traj.image_size), goal), (z, q, du),
                                       allow_unused=True)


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


# --- learnable costs (psi = their nn.Parameters), learned by bi-level IRL (visirl_learning.irl) ------------


def _xy(z: torch.Tensor, image_size: int) -> torch.Tensor:
    """Keypoint positions in image-side units (px / image_size)."""
    return z[..., :2] / image_size


def rbf_basis(steps: int, centres: int, dtype=torch.float32, index: torch.Tensor | None = None,
              total: int | None = None) -> torch.Tensor:
    """(steps, J) Gaussian bumps over normalised time s = t / (total - 1) in [0, 1] (t = index, default 0..steps-1;
    total default steps), centres evenly spaced, width the spacing: defined for any number of steps."""
    index = torch.arange(steps) if index is None else index
    total = steps if total is None else total
    s = (index.to(dtype) / max(total - 1, 1)).clamp(0, 1)
    c = torch.linspace(0, 1, centres, dtype=dtype) if centres > 1 else torch.full((1,), 0.5, dtype=dtype)
    width = 1.0 / max(centres - 1, 1)
    return torch.exp(-0.5 * ((s[:, None] - c[None]) / width) ** 2)


class _GoalDistanceCost(Cost):
    """Sum over plan steps of per-(step, keypoint, axis) weights times squared distances to the goal's final
    keypoints (MBIRL's family); subclasses say how the weights depend on the step. Plus a fixed small
    action penalty, so the inner problem is well posed whatever psi is."""

    def __init__(self, num_keypoints: int, action_weight: float = 1e-3):
        super().__init__()
        self.k = num_keypoints
        self.action_weight = float(action_weight)

    def weights(self, steps: int, index: torch.Tensor | None = None, total: int | None = None) -> torch.Tensor:
        """(steps, K, 2) weights of plan steps at episode steps `index` (default 0..steps-1) of `total`."""
        raise NotImplementedError

    def per_candidate(self, traj: Trajectory, goal: Goal) -> torch.Tensor:
        steps = traj.z.shape[1] - 1
        g = _xy(goal.final(), traj.image_size)  # (K, 2) or (B, K, 2)
        d = (_xy(traj.z[:, 1:], traj.image_size) - g.unsqueeze(-3)).pow(2)  # (B, T, K, 2)
        return (d * self.weights(steps, *goal.step_index(steps))).sum((-1, -2, -3)) + self.action_weight * traj.du.pow(2).sum((-1, -2))

    def forward(self, traj: Trajectory, goal: Goal) -> torch.Tensor:
        return self.per_candidate(traj, goal).sum()


@register_cost("weighted")
class WeightedCost(_GoalDistanceCost):
    """The paper's C_psi: one weight per keypoint and axis (phi_x,k, phi_y,k), the same at every step."""

    def __init__(self, num_keypoints: int, **kw):
        super().__init__(num_keypoints, **kw)
        self.phi = nn.Parameter(torch.ones(num_keypoints, 2))

    def weights(self, steps: int, index=None, total=None) -> torch.Tensor:
        return self.phi.expand(steps, -1, -1)


@register_cost("time_dependent")
class TimeDependentCost(_GoalDistanceCost):
    """A weight per step, keypoint and axis, for a fixed horizon (longer plans reuse the last step's)."""

    def __init__(self, num_keypoints: int, horizon: int = 30, **kw):
        super().__init__(num_keypoints, **kw)
        self.horizon = int(horizon)
        self.phi = nn.Parameter(torch.ones(self.horizon, num_keypoints, 2))

    def weights(self, steps: int, index=None, total=None) -> torch.Tensor:
        index = torch.arange(steps) if index is None else index
        return self.phi.index_select(0, torch.clamp(index, max=self.horizon - 1))


@register_cost("rbf")
class RbfCost(_GoalDistanceCost):
    """Weights per keypoint and axis as a sum of J radial basis functions over normalised time: valid for
    any horizon (MBIRL's RBF cost assumed T = 10)."""

    def __init__(self, num_keypoints: int, centres: int = 5, **kw):
        super().__init__(num_keypoints, **kw)
        self.centres = int(centres)
        self.phi = nn.Parameter(torch.full((self.centres, num_keypoints, 2), 1.0 / self.centres))

    def weights(self, steps: int, index=None, total=None) -> torch.Tensor:
        return torch.einsum("tj,jkd->tkd", rbf_basis(steps, self.centres, self.phi.dtype, index, total), self.phi)


@register_cost("relational")
class RelationalCost(Cost):
    """Ours, for multi-stage tasks: over every pair of keypoints (i, j), the squared difference between their
    image distance d_ij(t) and a learned target distance m_ij(t), weighted by w_ij(t) >= 0; targets and
    weights are RBF-interpolated over normalised time. It can say "early on, keypoints a and b (gripper and
    cube) come together; at the end, b and c (cube and target) are close", independent of where in the image
    the scene is, which a distance to fixed goal keypoints cannot express when the cube starts elsewhere."""

    def __init__(self, num_keypoints: int, centres: int = 5, action_weight: float = 1e-3):
        super().__init__()
        self.k = num_keypoints
        self.centres = int(centres)
        self.action_weight = float(action_weight)
        i, j = torch.triu_indices(num_keypoints, num_keypoints, 1)
        self.register_buffer("pair_i", i, persistent=False)
        self.register_buffer("pair_j", j, persistent=False)
        p = len(i)
        self.log_w = nn.Parameter(torch.full((self.centres, p), -1.0))  # softplus(-1) ~ 0.31
        self.target = nn.Parameter(torch.full((self.centres, p), 0.3))

    def pair_distances(self, z: torch.Tensor, image_size: int) -> torch.Tensor:
        xy = _xy(z, image_size)
        return (xy[..., self.pair_i, :] - xy[..., self.pair_j, :]).pow(2).sum(-1).add(1e-8).sqrt()

    def prepare(self, demos_z, demos_q, image_size: int, calibration=None) -> None:
        self.init_targets(demos_z, image_size)

    @torch.no_grad()
    def init_targets(self, demo_z: torch.Tensor, image_size: int) -> None:
        """Targets from the demonstrations: their mean pair distances, RBF-projected (least squares)."""
        d = self.pair_distances(demo_z, image_size).mean(0)  # (T, P)
        basis = rbf_basis(d.shape[0], self.centres, d.dtype)
        norm = basis / basis.sum(1, keepdim=True)
        # The normal equations in float64, not torch.linalg.lstsq: MKL's lstsq gives results that differ in the
        # last bits with the arrays' memory alignment, so the same demos gave different weights from run to run.
        a = norm.double()
        self.target.copy_(torch.linalg.solve(a.T @ a, a.T @ d.double()).to(self.target.dtype))

    def per_candidate(self, traj: Trajectory, goal: Goal) -> torch.Tensor:
        steps = traj.z.shape[1] - 1
        basis = rbf_basis(steps, self.centres, traj.z.dtype, *goal.step_index(steps))
        w = basis @ torch.nn.functional.softplus(self.log_w)  # (T, P)
        m = (basis / basis.sum(1, keepdim=True)) @ self.target
        d = self.pair_distances(traj.z[:, 1:], traj.image_size)  # (B, T, P)
        return (w * (d - m).pow(2)).sum((-1, -2)) + self.action_weight * traj.du.pow(2).sum((-1, -2))

    def forward(self, traj: Trajectory, goal: Goal) -> torch.Tensor:
        return self.per_candidate(traj, goal).sum()


class CostWrapper(Cost):
    """A cost with a penalty added (`inner` the cost itself): gates, failures and retries are the inner cost's."""

    inner: Cost

    def hold(self, goal: Goal, step: int, q: np.ndarray, tolerance: float, z=None) -> int | None:
        return self.inner.hold(goal, step, q, tolerance, z=z)

    def failed(self, goal: Goal, step: int, q: np.ndarray) -> bool:
        return self.inner.failed(goal, step, q)

    def home_goal(self, goal: Goal, q_start: np.ndarray) -> Goal | None:
        return self.inner.home_goal(goal, q_start)

    def forward(self, traj: Trajectory, goal: Goal) -> torch.Tensor:
        return self.per_candidate(traj, goal).sum()


class WithinData(CostWrapper):
    """A cost plus a penalty for planned joint states outside the region the dynamics was trained on:
    weight * sum relu(|q - mean| - k std)^2 over the arm joints, with the dynamics model's input statistics.
    Keeps a planner from exploiting the model where it has never seen data (a simple trust region)."""

    def __init__(self, cost: Cost, dynamics, weight: float = 10.0, k_sigma: float = 2.0):
        super().__init__()
        self.inner, self.weight, self.k_sigma = cost, float(weight), float(k_sigma)
        k = dynamics.cfg.num_keypoints
        self.register_buffer("mean", dynamics.in_mean[3 * k:3 * k + 7].detach().clone())
        self.register_buffer("std", dynamics.in_std[3 * k:3 * k + 7].detach().clone())
        self.name = f"{cost.name}+within_data"

    def _excess(self, q: torch.Tensor) -> torch.Tensor:
        return torch.relu((q[:, 1:, :7] - self.mean).abs() - self.k_sigma * self.std)

    def per_candidate(self, traj: Trajectory, goal: Goal) -> torch.Tensor:
        return self.inner.per_candidate(traj, goal) + self.weight * self._excess(traj.q).pow(2).sum((-1, -2))

    def trajectory_grad(self, traj: Trajectory, goal: Goal):
        gz, gq, gu = self.inner.trajectory_grad(traj, goal)
        extra = torch.zeros_like(traj.q)
        extra[:, 1:, :7] = 2 * self.weight * self._excess(traj.q) * torch.sign(traj.q[:, 1:, :7] - self.mean)
        return gz, extra if gq is None else gq + extra, gu


class EnsembleDisagreement(CostWrapper):
    """A cost plus a penalty on where the learned dynamics' ensemble members disagree (an uncertainty-aware
    planner, as PETS / MBPO-style planners penalise epistemic uncertainty): at each plan step t, each member's
    prediction of the next keypoints from the planned state (z_t, q_t, q_t-1) and action du_t; the penalty is
    weight * sum_t mean_k (the members' variance of keypoint k's x, y, in px^2). Plans then stay where the
    members were trained on data and agree. The first step's q_t-1 is taken as q_0 (the trajectory does not
    carry the state before it)."""

    def __init__(self, cost: Cost, dynamics, weight: float = 0.1):
        super().__init__()
        if not hasattr(dynamics, "step_members") or dynamics.cfg.ensemble < 2:
            raise ValueError("EnsembleDisagreement needs a dynamics ensemble of at least 2 members")
        self.inner, self.model, self.weight = cost, dynamics, float(weight)
        self.name = f"{cost.name}+disagreement"
        self.uses_keypoints = True  # the penalty reads the planned keypoints
        for attr in ("joint_rollout", "scores"):
            if hasattr(cost, attr):
                setattr(self, attr, getattr(cost, attr))

    def disagreement(self, traj: Trajectory) -> torch.Tensor:
        """(B, T) the members' mean keypoint variance (px^2) at each plan step's prediction."""
        e = self.model.cfg.ensemble
        z, q, du = traj.z[:, :-1], traj.q[:, :-1], traj.du
        q_prev = torch.cat([q[:, :1], q[:, :-1]], dim=1)
        rep = lambda x: x.reshape(-1, *x.shape[2:]).expand(e, *(-1 for _ in x.shape[1:]))  # noqa: E731
        z_next, _ = self.model.step_members(rep(z), rep(q), rep(q_prev), rep(du))  # (E, B*T, K, 3)
        var = z_next[..., :2].var(0, unbiased=False).sum(-1).mean(-1)  # (B*T,)
        return var.reshape(z.shape[0], z.shape[1])

    def per_candidate(self, traj: Trajectory, goal: Goal) -> torch.Tensor:
        return self.inner.per_candidate(traj, goal) + self.weight * self.disagreement(traj).sum(-1)
