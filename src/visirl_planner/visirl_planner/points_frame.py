"""The points-frame costs: the paper's three parameterisations on 3D keypoints, with goals in the objects' frames.

The state is the keypoints lifted into the robot's base frame (m; DynamicsConfig.state "points": an RGB-D camera's
depth at each image keypoint, through the published calibration) and the joints; the plan is a sequence of
end-effector actions (grasp-frame step, yaw, finger opening) that the learned dynamics rolls out. The cost reads
the predicted keypoints and the predicted finger opening (proprioception); no forward kinematics, no posture, no
replayed joints or finger commands.

- **Roles of the keypoints**, found once from the demonstrations (no labels): the *cube keypoint* is, among those
  that stay put until the grasp, the one whose first position varies most between demos (the one object placed at
  random; a robust spread) times how far it travels between the grasp and the release (it is carried); *static* keypoints move less than
  STATIC_M per step on average; the *target keypoint* is the static one nearest to where the cube keypoint is when
  the fingers open (the release, from the demos' finger opening); the *hand keypoints* are the moving ones (moving
  before the grasp too, where there are such) whose offset to the cube keypoint varies least while the cube is
  carried, from the grasp to the release in every demo (median distance from the median offset).
- **The goal** (object frame): the keypoint path of the demonstration whose cube started nearest, every moving
  keypoint moved by (cube seen now - the demo's cube at its start) until the grasp, blending into (target seen
  now - the demo's target) by the release (`task_frame.frame_blend`, from the demo's finger opening); the
  finger-opening targets are the demo's measured openings. A moved target or a pushed cube moves the goal.
- **Progress** instead of a clock or gates: at each decision the controller asks `progress` how far along the goal
  the scene is: the demo step, at or after the last one and at most PROGRESS_WINDOW ahead of it, whose hand and
  cube keypoints and finger opening are nearest to those seen now (measured in keypoint space; a hand that lags
  keeps the goal where it is). The plan then aims at the steps after it.
- **psi** (learned by bi-level IRL): softplus-positive weights per keypoint and axis on the squared distance (in
  units of POINT_SCALE) and one on the finger opening (units of OPEN_SCALE), over the goal's steps as RBFs
  (`points_frame`), constant (`points_frame_weighted`) or per step (`points_frame_time_dependent`).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from visirl_planner.costs import Cost, Goal, Trajectory, register_cost, rbf_basis
from visirl_planner.task_frame import finger_opening, frame_blend, landmarks

POINT_SCALE = 0.02
"""m: keypoint errors are measured in units of 2 cm."""
OPEN_SCALE = 0.01
"""m: finger-opening errors in units of 1 cm."""
STATIC_M = 0.004
"""m per 5 Hz step: keypoints that move less than this on average over the demos are static."""
HAND_KEYPOINTS = 3
"""How many keypoints stand for the hand (progress and the hand's share of the cost)."""
PROGRESS_WINDOW = 3
"""Demo steps the progress may advance per decision."""


def _first(z: torch.Tensor, steps: int = 3) -> torch.Tensor:
    """(D, K, 3) each demo's keypoints at its start: the median over its first `steps` steps (noise of the lift)."""
    return z[:, :steps].median(dim=1).values


def point_roles(demos_z: torch.Tensor, demos_q: torch.Tensor, lengths=None) -> dict:
    """Roles of the K keypoints from demonstrations (D, T, K, 3) m and their joints (D, T, 9): {"cube": k, "target":
    k or None, "static": [k...], "hand": [k...]} (module docstring)."""
    z = torch.as_tensor(demos_z, dtype=torch.float64)
    d, _t, k = z.shape[:3]
    lengths = [z.shape[1]] * d if lengths is None else [int(n) for n in lengths]
    first = _first(z)  # (D, K, 3)
    marks = [landmarks(np.asarray(demos_q[i]), n) for i, n in enumerate(lengths)]
    still = _still_until_grasp(z, marks)
    cube = _cube_keypoint(z, first, marks, still)
    motion = torch.stack([(z[i, 1:n] - z[i, :n - 1]).norm(dim=-1).median(0).values for i, n in enumerate(lengths)])
    static = [j for j in range(k) if j != cube and float(motion.mean(0)[j]) < STATIC_M]
    carry_rel, release_at = [], []
    for i, (tg, tr) in enumerate(marks):
        carry_rel.append(z[i, tg:tr + 1] - z[i, tg:tr + 1, cube:cube + 1])  # (steps, K, 3) offsets while carried
        release_at.append(z[i, tr, cube])
    release = torch.stack(release_at).median(0).values  # (3,) where the cube is let go
    target = min(static, key=lambda j: float((first[:, j].median(0).values - release).norm())) if static else None
    moving = [j for j in range(k) if j != cube and j not in static]
    approach = [j for j in moving if float(still[j]) >= STATIC_M]  # the hand moves before the grasp
    moving = approach or moving
    rel = torch.cat(carry_rel)  # (N, K, 3); robust spread, as the cube's: the hand holds the cube rigidly
    offsets = (rel - rel.median(0).values).norm(dim=-1).median(0).values
    hand = sorted(moving, key=lambda j: float(offsets[j]))[:HAND_KEYPOINTS]
    return {"cube": cube, "target": target, "static": static, "hand": hand}


def _still_until_grasp(z: torch.Tensor, marks: list[tuple[int, int]]) -> torch.Tensor:
    """(K,) each keypoint's median step (m) before the grasp, median over the demos: ~0 for what waits to be
    picked up or stays, the hand's approach for the hand."""
    steps = []
    for i, (tg, _tr) in enumerate(marks):
        n = max(tg, 2)
        steps.append((z[i, 1:n] - z[i, :n - 1]).norm(dim=-1).median(0).values)
    return torch.stack(steps).median(0).values


def _cube_keypoint(z: torch.Tensor, first: torch.Tensor, marks: list[tuple[int, int]], still: torch.Tensor) -> int:
    """The keypoint on the cube: among those that stay put until the grasp (`still` < STATIC_M), the one whose
    start varies most between demos (median distance from the demos' median start: robust to a keypoint that
    jumps at a depth edge in some demos) times how far it travels from the grasp to the release (the cube is
    carried; the background is not). All keypoints are candidates if none stays put."""
    d, k = first.shape[:2]
    if d < 2:
        return 0
    spread = (first - first.median(0).values).norm(dim=-1).median(0).values  # (K,)
    carried = torch.stack([(z[i, tr] - z[i, tg]).norm(dim=-1) for i, (tg, tr) in enumerate(marks)]).median(0).values
    score = spread * carried
    candidates = [j for j in range(k) if float(still[j]) < STATIC_M] or list(range(k))
    return max(candidates, key=lambda j: float(score[j]))


class _PointsFrameCost(Cost):
    """Sum over plan steps of sum_k,axis w_k,a(s) (z_s,k,a - g_s,k,a)^2 / POINT_SCALE^2 + w_open(s) (o_s - o*_s)^2 /
    OPEN_SCALE^2 + a small action penalty: z the keypoints the learned dynamics predicts (m, base frame), o the finger
    opening of its predicted joints, (g, o*) the goal in the objects' frames (module docstring); static keypoints
    other than the target are not scored. Subclasses say how w depends on the goal step s."""

    joint_rollout = "model"
    """The joints (the finger opening) as the learned dynamics predicts them under the end-effector actions."""
    needs_demo_joints = True
    """The demos' joints give the landmarks (finger opening) and the opening targets."""
    uses_keypoints = True
    scores = ("keypoints", "joints")

    def __init__(self, num_keypoints: int, action_weight: float = 1e-3, opening_lead: int = -1):
        super().__init__()
        self.k = int(num_keypoints)
        self.action_weight = float(action_weight)
        self.opening_lead = int(opening_lead)
        """Goal rows the finger-opening target may look ahead of the plan's first: -1 every plan step has its own
        row's opening (the demo's clock along the horizon); L >= 0: plan step s aims at row min(s, L) (0: the
        opening of the demo step just after the scene's progress, over the whole plan: the fingers follow the
        progress instead of leading it)."""
        self.register_buffer("mask", torch.ones(self.k))  # keypoints scored (static ones but the target: 0)
        self.register_buffer("roles", torch.full((3 + HAND_KEYPOINTS,), -1, dtype=torch.long))  # cube, target, n, hand

    # --- weights (the parameterisations) ------------------------------------------------------------------

    def weights(self, steps: int, index: torch.Tensor, total: int) -> tuple[torch.Tensor, torch.Tensor]:
        """((steps, K, 3) keypoint weights, (steps,) opening weights) of goal steps `index` of `total`."""
        raise NotImplementedError

    # --- roles and goals ------------------------------------------------------------------------------------

    def prepare(self, demos_z, demos_q, image_size: int, calibration=None) -> None:
        r = point_roles(demos_z, demos_q)
        self.set_roles(r)

    def set_roles(self, r: dict) -> None:
        with torch.no_grad():
            self.mask.fill_(1.0)
            for j in r["static"]:
                if j != r["target"]:
                    self.mask[j] = 0.0
            hand = list(r["hand"])[:HAND_KEYPOINTS]
            self.roles.copy_(torch.tensor([r["cube"], -1 if r["target"] is None else r["target"], len(hand)]
                                          + hand + [-1] * (HAND_KEYPOINTS - len(hand))))

    @property
    def cube(self) -> int:
        return int(self.roles[0])

    @property
    def target(self) -> int | None:
        return None if int(self.roles[1]) < 0 else int(self.roles[1])

    @property
    def hand(self) -> list[int]:
        return [int(j) for j in self.roles[3:3 + int(self.roles[2])]]

    def _check_prepared(self) -> None:
        if int(self.roles[0]) < 0:
            raise RuntimeError(f"{self.name}: prepare() was not called (no keypoint roles)")

    def object_path(self, demo_z: torch.Tensor, demo_q: torch.Tensor, z0: torch.Tensor) -> torch.Tensor:
        """A demo's keypoint path (T, K, 3) moved into the frame of the objects seen in z0 (K, 3): moving keypoints by
        the cube's offset until the grasp, blending into the target's by the release; static ones stay put."""
        self._check_prepared()
        demo_z = torch.as_tensor(demo_z, dtype=torch.float32)
        start = _first(demo_z[None])[0]
        shift_cube = z0[self.cube] - start[self.cube]
        shift_target = torch.zeros(3) if self.target is None else z0[self.target] - start[self.target]
        beta = frame_blend(torch.as_tensor(demo_q, dtype=torch.float32))[:, None, None]  # (T, 1, 1)
        shift = beta * shift_cube + (1 - beta) * shift_target
        moving = (self.mask > 0).clone()
        if self.target is not None:
            moving[self.target] = False
        path = demo_z.clone()
        path[:, moving] = path[:, moving] + shift
        if self.target is not None:  # the target stays where it is seen
            path[:, self.target] = z0[self.target]
        return path

    def _goal(self, path: torch.Tensor, opening: torch.Tensor, aim: dict | None = None) -> Goal:
        """Goal rows = demo steps 1..T-1 (row r is demo step r + 1); the opening targets ride in the joints' finger
        entries (each finger half of it)."""
        q = torch.zeros(*path.shape[:-2], 9)
        q[..., 7] = q[..., 8] = opening / 2
        return Goal(path[..., 1:, :, :], q[..., 1:, :], 0, path.shape[-3] - 1, aim=aim)

    def demo_goal(self, demos_z, demos_q, demos_u=None) -> Goal:
        """IRL plans each demonstration against its own path (its objects are where it saw them)."""
        return self._goal(torch.as_tensor(demos_z, dtype=torch.float32), finger_opening(torch.as_tensor(demos_q)).float())

    def nearest_demo(self, demos_z: torch.Tensor, z0: torch.Tensor) -> int:
        """The demonstration whose cube keypoint started nearest to the one seen in z0 (K, 3)."""
        self._check_prepared()
        first = _first(torch.as_tensor(demos_z, dtype=torch.float32))
        return int((first[:, self.cube] - z0[self.cube]).norm(dim=-1).argmin())

    def episode_goal(self, demos_z, demos_q, z0, demos_u=None) -> Goal:
        z0 = torch.as_tensor(z0, dtype=torch.float32)
        i = self.nearest_demo(demos_z, z0)
        path = self.object_path(demos_z[i], demos_q[i], z0)
        opening = finger_opening(torch.as_tensor(demos_q[i])).float()
        return self._goal(path, opening, aim={"path": path, "opening": opening, "demo": i, "progress": 0})

    # --- progress -------------------------------------------------------------------------------------------

    def progress(self, goal: Goal, z: np.ndarray, q: np.ndarray) -> int:
        """How far along `goal` (an `episode_goal`) the scene is: the demo step, at or after the last answer and at
        most PROGRESS_WINDOW ahead, whose hand and cube keypoints (m) and finger opening are nearest to those seen
        now (z (K, 3), q (9,)). Stored in goal.aim, so each episode's goal keeps its own."""
        aim = goal.aim
        path, opening, last = aim["path"], aim["opening"], int(aim["progress"])
        rows = torch.arange(last, min(last + PROGRESS_WINDOW, len(path) - 1) + 1)
        z = torch.as_tensor(z, dtype=torch.float32)
        keys = self.hand + [self.cube]
        d = (path[rows][:, keys] - z[keys]).norm(dim=-1).mean(-1)
        d = d + (opening[rows] - float(q[7] + q[8])).abs()
        aim["progress"] = int(rows[int(d.argmin())])
        return aim["progress"]

    def goal_from_progress(self, goal: Goal, s: int) -> Goal:
        """The goal's rows after demo step s (plan step 1 aims at demo step s + 1), time-indexed from there."""
        if s <= 0:
            return Goal(goal.z, goal.q, goal.t0, goal.total)
        return goal.from_step(s - 1)

    # --- the cost -------------------------------------------------------------------------------------------

    def per_candidate(self, traj: Trajectory, goal: Goal) -> torch.Tensor:
        steps = traj.z.shape[1] - 1
        w, w_open = self.weights(steps, *goal.step_index(steps))
        d = (traj.z[:, 1:] - goal.per_step(steps)).pow(2) / POINT_SCALE ** 2  # (B, T, K, 3)
        c = (d * w * self.mask[:, None]).sum((-1, -2, -3))
        target = finger_opening(goal.joints_per_step(steps))  # (steps,) or (B, steps)
        if self.opening_lead >= 0:
            target = target[..., torch.clamp(torch.arange(steps), max=self.opening_lead)]
        o = (finger_opening(traj.q[:, 1:]) - target).pow(2) / OPEN_SCALE ** 2
        return c + (o * w_open).sum(-1) + self.action_weight * traj.du.pow(2).sum((-1, -2))

    def forward(self, traj: Trajectory, goal: Goal) -> torch.Tensor:
        return self.per_candidate(traj, goal).sum()


def _softplus_init(value: float) -> float:
    """psi with softplus(psi) = value."""
    return float(np.log(np.expm1(value)))


@register_cost("points_frame_weighted")
class PointsFrameWeightedCost(_PointsFrameCost):
    """The paper's C_psi on 3D keypoints in the objects' frames: one weight per keypoint and axis (and one on the
    finger opening), the same at every step."""

    def __init__(self, num_keypoints: int, **kw):
        super().__init__(num_keypoints, **kw)
        self.psi = nn.Parameter(torch.full((num_keypoints, 3), _softplus_init(1.0)))
        self.psi_open = nn.Parameter(torch.tensor(_softplus_init(1.0)))

    def weights(self, steps, index, total):
        sp = torch.nn.functional.softplus
        return sp(self.psi).expand(steps, -1, -1), sp(self.psi_open).expand(steps)


@register_cost("points_frame_time_dependent")
class PointsFrameTimeDependentCost(_PointsFrameCost):
    """A weight per goal step, keypoint and axis (and per step on the finger opening), for a fixed number of
    steps (later steps reuse the last one's)."""

    def __init__(self, num_keypoints: int, horizon: int = 40, **kw):
        super().__init__(num_keypoints, **kw)
        self.horizon = int(horizon)
        self.psi = nn.Parameter(torch.full((self.horizon, num_keypoints, 3), _softplus_init(1.0)))
        self.psi_open = nn.Parameter(torch.full((self.horizon,), _softplus_init(1.0)))

    def weights(self, steps, index, total):
        sp = torch.nn.functional.softplus
        i = torch.clamp(index, max=self.horizon - 1)
        return sp(self.psi.index_select(0, i)), sp(self.psi_open.index_select(0, i))


@register_cost("points_frame")
class PointsFrameRbfCost(_PointsFrameCost):
    """Weights per keypoint and axis (and on the finger opening) as sums of J radial basis functions over the goal's
    normalised time: defined for demos of any length."""

    def __init__(self, num_keypoints: int, centres: int = 5, **kw):
        super().__init__(num_keypoints, **kw)
        self.centres = int(centres)
        self.psi = nn.Parameter(torch.full((self.centres, num_keypoints, 3), _softplus_init(1.0)))
        self.psi_open = nn.Parameter(torch.full((self.centres,), _softplus_init(1.0)))

    def weights(self, steps, index, total):
        sp = torch.nn.functional.softplus
        basis = rbf_basis(steps, self.centres, self.psi.dtype, index, total)
        basis = basis / basis.sum(1, keepdim=True)
        return torch.einsum("tj,jkd->tkd", basis, sp(self.psi)), basis @ sp(self.psi_open)
