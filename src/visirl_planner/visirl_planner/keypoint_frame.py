"""The keypoint-frame cost (ours): the paper's visual MPC with goals in the frame of the perceived objects.

The paper's costs compare the predicted keypoints with a demonstration shifted by *each keypoint's own* start
offset, which sends the gripper's keypoints to where the demo's gripper went over the *demo's* cube. This cost
scores the keypoints the learned dynamics predicts (no forward kinematics anywhere: it declares `scores`) against
the keypoint path of the demonstration whose cube was seen nearest, moved in the image by where the cube is seen
now:

- **roles of the keypoints**, found once from the demonstrations without any label or kinematics: the *cube
  keypoint* is the one whose first position varies most between demos (`CUBE_SPREAD_PX`; else the one that
  stays still while the fingers are open and moves once they have closed: the grasp and release steps come
  from the finger opening, proprioception, `task_frame.landmarks`); *static* keypoints (background, the
  target cube) hardly move in any demo; the *hand keypoints* are the moving ones whose offset to the cube
  keypoint at the grasp varies least between demos (what the gripper looks like next to the cube);
- **the goal**: the nearest demo's keypoints, every moving keypoint shifted by (cube seen now - demo's cube at
  its start) until the grasp, blending to no shift by the release (the target stands where the demos' did);
  static keypoints are compared with where they are seen (no cost); the finger opening follows the demo's
  commands (the joint state, not vision); the *arm posture* (a single view cannot tell how far along the
  camera's rays the hand is; the joints can) is the demo's, moved by the change of the *grasp-posture map*
  between its cube and the one seen now: a quadratic least-squares map from the cube keypoint's first image
  position to the arm joints the demonstrations grasped with (`fit_posture_map`; learned against a keypoint,
  no kinematics), blending to the demo's own by the release;
- **the wrist camera** (MpcConfig.wrist_yaw): keypoints carry no yaw; the cube's angle in the wrist image turns
  the last joint so that the fingers close square to it (`turn`), and the grasp gate waits for it;
- **gates**: at the grasp and the release the controller waits until the hand keypoints seen now are within
  `hold_px` of the goal row (`Cost.hold` with the current keypoints);
- **retries**: fingers that closed on nothing (their opening, as task_frame) send the hand back to where its
  keypoints and joints were at the start and a new goal is made from what is seen there.

psi (learned by bi-level IRL): softplus-positive weights per keypoint and axis on the squared image distance,
one on the finger opening and one on the posture term; over time as RBFs (`keypoint_frame`), constant
(`keypoint_frame_weighted`) or per step (`keypoint_frame_time_dependent`): the paper's three parameterisations
with goals in the object frame.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from torch import nn

from visirl_planner.costs import Cost, Goal, Trajectory, register_cost, rbf_basis
from visirl_planner.task_frame import (OPEN, OPEN_SCALE, finger_opening, frame_blend, gate_rows, landmarks,
                                       missed_grasp, opening_targets)

PX_SCALE = 2.0
"""px: keypoint errors are measured in units of 2 px (about 3 cm at 96 px)."""
JOINT_SCALE = 0.1
"""rad: arm-joint errors to the demo's posture in units of 0.1 rad."""
STATIC_PX = 0.8
"""px per 5 Hz step: keypoints that move less than this on average over the demos are static."""
CUBE_SPREAD_PX = 3.0
"""px: the cube keypoint is the one whose first position varies most between the demos (the cube is the one
object placed at random; the arm starts at one pose, the target stands still) when that spread is at least
this; below it, the keypoint that is still before the grasp and moves after it. The motion rule alone chose an
arm keypoint on one of three pipeline chains: the hand reaching the cube drags the cube keypoint before the
grasp (2 px per step), so it looked no stiller than the arm's."""
HAND_KEYPOINTS = 3
"""How many keypoints stand for the hand at the gates."""
YAW_TOLERANCE = 0.1
"""rad: with a wrist camera (`turn`), the grasp gate also waits until joint 7 is this close to the turn that
squares the fingers with the cube seen in the wrist image."""
WRIST_TURN = 1.0
"""rad of joint 7 per rad of the cube's angle in the wrist image: the wrist camera sits on the hand, so turning
the last joint by a turns the image by a (the mount's calibration: hand pointing down, image angle measured as
visirl_perception.wrist_cube.image_angle; not a kinematic model of the arm)."""
POSTURE_FEATURES = 6
"""The grasp-posture map's features of the cube keypoint's image position (normalised): 1, x, y, x^2, y^2, xy."""


def posture_features(xy: torch.Tensor, degree: int = 2) -> torch.Tensor:
    """(..., POSTURE_FEATURES) quadratic features of normalised image positions (..., 2); those above `degree`
    are zero."""
    x, y = xy[..., 0], xy[..., 1]
    one = torch.ones_like(x)
    f = torch.stack([one, x, y, x * x, y * y, x * y], -1)
    keep = {0: 1, 1: 3}.get(degree, POSTURE_FEATURES)
    return torch.cat([f[..., :keep], torch.zeros_like(f[..., keep:])], -1)


def fit_posture_map(cube_xy: torch.Tensor, grasp_q: torch.Tensor, ridge: float = 1e-6):
    """(mu (2,), sd (2,), W (POSTURE_FEATURES, 7)): least squares of the demos' arm joints at the grasp (D, 7)
    on quadratic features of their cube keypoint's first image position (D, 2); linear below 12 demos, the
    mean below 4. The normal equations in float64 (as RelationalCost.init_targets: MKL's lstsq differs in the
    last bits with memory alignment)."""
    xy, q = cube_xy.double(), grasp_q.double()
    d = len(xy)
    mu = xy.mean(0)
    sd = xy.std(0).clamp(min=1.0) if d > 1 else torch.ones(2, dtype=xy.dtype)
    degree = 2 if d >= 12 else (1 if d >= 4 else 0)
    f = posture_features((xy - mu) / sd, degree)
    a = f.T @ f + ridge * torch.eye(POSTURE_FEATURES, dtype=f.dtype)
    w = torch.linalg.solve(a, f.T @ q)
    return mu.float(), sd.float(), w.float()


def keypoint_roles(demos_z: torch.Tensor, demos_q: torch.Tensor, lengths=None) -> dict:
    """FK-free roles of the K keypoints from demonstrations (D, T, K, 3) / (D, T, 9): {"cube": k, "static":
    [k...], "hand": [k...]} (see the module docstring)."""
    z = torch.as_tensor(demos_z, dtype=torch.float64)[..., :2]
    d, _t, k = z.shape[:3]
    lengths = [z.shape[1]] * d if lengths is None else list(lengths)
    pre, post, total, grasp_off = [], [], [], []
    for i in range(d):
        n = int(lengths[i])
        tg, tr = landmarks(np.asarray(demos_q[i]), n)
        step = (z[i, 1:n] - z[i, : n - 1]).norm(dim=-1)  # (n-1, K) px per step
        pre.append(step[: max(tg, 1)].mean(0))
        post.append(step[tg: max(tr, tg + 1)].mean(0))
        total.append(step.mean(0))
        grasp_off.append(z[i, tg])
    pre, post, total = torch.stack(pre).mean(0), torch.stack(post).mean(0), torch.stack(total).mean(0)
    start_spread = z[:, 0].std(0).norm(dim=-1) if d > 1 else torch.zeros(k, dtype=z.dtype)  # (K,) px
    if float(start_spread.max()) >= CUBE_SPREAD_PX:  # the one object placed at random: where it starts varies
        cube = int(start_spread.argmax())
    else:  # one demo, or cubes that all started at one spot: still until the grasp, carried after it
        cube = int((post - 3 * pre).argmax())
    static = [j for j in range(k) if j != cube and float(total[j]) < STATIC_PX]
    moving = [j for j in range(k) if j != cube and j not in static]
    g = torch.stack(grasp_off)  # (D, K, 2)
    spread = (g - g[:, cube: cube + 1]).std(0).norm(dim=-1)  # (K,) px
    hand = sorted(moving, key=lambda j: float(spread[j]))[:HAND_KEYPOINTS]
    return {"cube": cube, "static": static, "hand": hand, "spread": spread.float()}


@register_cost("keypoint_frame")
class KeypointFrameCost(Cost):
    """Sum over plan steps of sum_k,axis w_k,a(t) (z_t,k,a - g_t,k,a)^2 / (2 px)^2 + w_open(t) (o(q_t) -
    o*_t)^2 / (1 cm)^2 + posture_weight w_post(t) |q_t - q*_t|^2 / (0.1 rad)^2 (arm joints) plus a small action
    penalty; z the keypoints the learned dynamics predicts, q the planned (commanded) joints, (g, o*, q*) the
    goal (module docstring). Each w is softplus of psi spanned over time by the parameterisation."""

    joint_rollout = "commanded"
    """Plans predict the keypoints with the learned dynamics and roll the joints out as commanded (what a
    position-controlled arm does; the opening term reads the fingers' commanded joints)."""
    needs_demo_joints = True
    """The demos' joints give the landmarks (finger opening) and the opening targets."""
    uses_keypoints = True
    scores = ("keypoints", "joints")
    """What the cost reads of a planned trajectory: predicted keypoints and the planned joints (finger opening,
    posture); no forward kinematics, no object poses."""

    parameterisation = "rbf"
    """How psi spans time (the paper's three): 'rbf' (J radial basis functions over normalised episode time),
    'weighted' (one weight per keypoint and axis, the same at every step) or 'time_dependent' (one per episode
    step, the last reused beyond `horizon`)."""

    def __init__(self, num_keypoints: int, centres: int = 5, action_weight: float = 1e-3, hold_px: float = 1.5,
                 posture_weight: float = 15.0, horizon: int = 40):
        super().__init__()
        self.k = int(num_keypoints)
        self.centres = int(centres)
        self.horizon = int(horizon)
        self.action_weight = float(action_weight)
        self.hold_px = float(hold_px)
        self.posture_weight = float(posture_weight)
        rows = {"rbf": self.centres, "weighted": 1, "time_dependent": self.horizon}[self.parameterisation]
        # psi: (rows, 2K + 2) before softplus: each keypoint's x and y 0.02, the opening 0.02 (as task_frame's
        # position / opening), the posture 0.02 x posture_weight
        self.log_w = nn.Parameter(torch.full((rows, 2 * self.k + 2), -3.902))
        self.register_buffer("cube_k", torch.zeros((), dtype=torch.long))
        self.register_buffer("moving", torch.ones(self.k))
        """1 for the keypoints the goal moves with the cube (not static, the cube's included)."""
        self.register_buffer("hand_k", torch.zeros(HAND_KEYPOINTS, dtype=torch.long))
        self.register_buffer("posture_mu", torch.zeros(2))
        self.register_buffer("posture_sd", torch.ones(2))
        self.register_buffer("posture_w", torch.zeros(POSTURE_FEATURES, 7))
        """The grasp-posture map (`fit_posture_map`): the arm joints the demos grasped with, against where their
        cube keypoint was first seen; zero until `prepare`."""

    @torch.no_grad()
    def prepare(self, demos_z, demos_q, image_size: int, calibration=None) -> None:
        """The keypoints' roles from the demonstrations (`keypoint_roles`) and the grasp-posture map
        (`fit_posture_map`)."""
        roles = keypoint_roles(demos_z, demos_q)
        q = torch.as_tensor(demos_q, dtype=torch.float32)
        grasp = torch.stack([q[i, landmarks(q[i].numpy())[0], :7] for i in range(len(q))])
        mu, sd, w = fit_posture_map(torch.as_tensor(demos_z)[:, 0, roles["cube"], :2], grasp)
        self.posture_mu.copy_(mu)
        self.posture_sd.copy_(sd)
        self.posture_w.copy_(w)
        self.cube_k.fill_(roles["cube"])
        self.moving.fill_(1.0)
        for j in roles["static"]:
            self.moving[j] = 0.0
        hand = roles["hand"] + [roles["cube"]] * (HAND_KEYPOINTS - len(roles["hand"]))
        self.hand_k.copy_(torch.tensor(hand[:HAND_KEYPOINTS]))
        self.roles = roles

    # --- goals -------------------------------------------------------------------------------------------------

    @torch.no_grad()
    def path(self, demo_z: torch.Tensor, beta: torch.Tensor, z0: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
        """(T, K, 3) the demo's keypoints with the moving ones shifted by `shift` (2,) px until the grasp, blending
        to none by the release (beta (T,): the demo's `frame_blend`); static ones where z0 sees them."""
        out = demo_z.clone()
        m = self.moving[None, :, None]
        own = (z0[:, :2] - demo_z[0, :, :2])[None]  # the paper's relative shift, for static keypoints
        out[..., :2] = out[..., :2] + m * beta[:, None, None] * shift[None, None] + (1 - m) * own
        return out

    def grasp_posture(self, cube_xy: torch.Tensor) -> torch.Tensor:
        """(7,) rad: the arm joints the demonstrations grasp a cube with whose keypoint is seen at cube_xy (2,)
        px (the grasp-posture map; joints learned against a keypoint, no kinematics)."""
        f = posture_features((torch.as_tensor(cube_xy, dtype=torch.float32) - self.posture_mu) / self.posture_sd)
        return f @ self.posture_w

    @torch.no_grad()
    def posture_path(self, demo_q: torch.Tensor, beta: torch.Tensor, cube_xy: torch.Tensor | None) -> torch.Tensor:
        """(T, 9) the demo's joints with the arm moved by (grasp posture for the cube seen at cube_xy - the demo's
        own grasp posture) until the grasp, blending to no change by the release (beta, as `path` moves the
        keypoints); cube_xy None: the demo's joints."""
        if cube_xy is None or not bool(self.posture_w.abs().sum() > 0):
            return demo_q
        tg, _ = landmarks(demo_q.numpy())
        delta = self.grasp_posture(cube_xy) - demo_q[tg, :7]
        out = demo_q.clone()
        out[:, :7] = out[:, :7] + beta[:, None] * delta[None]
        return out

    def _goal(self, demo_z, demo_q, demo_u, z0, shift, aim=None, cube_xy=None) -> Goal:
        beta = frame_blend(demo_q)  # (T,) 1 until the grasp, 0 from the release: keypoints and joints alike
        z = self.path(demo_z, beta, z0, shift)
        grip = torch.zeros(len(demo_z), 4)
        grip[:, 3] = opening_targets(demo_q, demo_u)
        q = self.posture_path(demo_q, beta, cube_xy)
        if aim is not None:
            aim = {**aim, "q": q[1:], "blend": beta[1:]}
        return Goal(z[1:], q[1:], 0, len(demo_z) - 1, grip[1:], gate_rows(demo_q), aim=aim)

    @torch.no_grad()
    def demo_goal(self, demos_z, demos_q, demos_u=None) -> Goal:
        goals = [self._goal(z, q, None if demos_u is None else demos_u[i], z[0], torch.zeros(2))
                 for i, (z, q) in enumerate(zip(demos_z, demos_q))]
        return Goal(torch.stack([g.z for g in goals]), torch.stack([g.q for g in goals]), 0, demos_z.shape[1] - 1,
                    torch.stack([g.grip for g in goals]))

    @torch.no_grad()
    def episode_goal(self, demos_z, demos_q, z0, demos_u=None) -> Goal:
        """The demo whose cube keypoint started nearest the one seen in z0, moved onto it: its keypoints by the
        cube keypoint's shift, its arm joints by the grasp-posture map's change (`posture_path`)."""
        z0 = torch.as_tensor(z0, dtype=torch.float32)
        c = int(self.cube_k)
        d = int(((demos_z[:, 0, c, :2] - z0[None, c, :2]) ** 2).sum(-1).argmin())
        shift = z0[c, :2] - demos_z[d, 0, c, :2]
        return self._goal(demos_z[d], demos_q[d], None if demos_u is None else demos_u[d], z0, shift,
                          aim={"demo": d, "z0": z0}, cube_xy=z0[c, :2])

    def hold(self, goal: Goal, step: int, q, tolerance: float, z=None) -> int | None:
        """The gate row `step` would plan past while the hand keypoints seen now (z; at the release, and the cube
        keypoint, on its own) are farther than hold_px (mean) from that row's, or (at the grasp, after a `turn`)
        joint 7 is farther than YAW_TOLERANCE from the turn; `tolerance` (metres, for kinematic costs) is not
        used."""
        if step not in goal.gates or z is None:
            return None
        z = torch.as_tensor(np.asarray(z), dtype=torch.float32)
        err = lambda k: float((z[k, :2] - goal.z[step, k, :2]).norm(dim=-1).mean())  # noqa: E731
        arrived = err(self.hand_k) <= self.hold_px
        if arrived and len(goal.gates) > 1 and step == goal.gates[-1]:  # the release: the carried cube too
            arrived = err(self.cube_k[None]) <= self.hold_px
        turn = None if goal.aim is None else goal.aim.get("turn")
        if arrived and turn is not None and step == goal.gates[0]:
            arrived = abs(float(np.asarray(q)[6]) - turn) <= YAW_TOLERANCE
        return None if arrived else step

    @torch.no_grad()
    def turn(self, goal: Goal, step: int, q, angle: float) -> Goal:
        """The goal with joint 7 turned so that the fingers close square to the cube, from the cube's angle in
        the wrist image (`angle` rad, mod 90 deg; MpcConfig.wrist_yaw) seen at the joints q, until the grasp
        (`step`, the controller's goal step, not past the grasp row): joint 7's goal is q7 + WRIST_TURN angle (of
        the square's four equivalent angles, the one nearest the last turn, else the smallest), blending back to
        the demo's by the release as the rest of the goal does. The grasp gate then also waits for it (`hold`).
        Goals without an aim (IRL's) are returned as they are."""
        if goal.aim is None or "q" not in goal.aim or not goal.gates or step > goal.gates[0] or goal.q is None:
            return goal
        quarter = np.pi / 2
        q7 = float(np.asarray(q)[6])
        options = q7 + WRIST_TURN * (float(angle) + quarter * np.arange(-2, 3))
        last = goal.aim.get("turn")
        target = float(options[np.argmin(np.abs(options - (q7 if last is None else last)))])
        base, blend = goal.aim["q"], goal.aim["blend"]
        joints = base.clone()
        joints[:, 6] = base[:, 6] + blend * (target - base[goal.gates[0], 6])
        return dataclasses.replace(goal, q=joints, aim={**goal.aim, "turn": target})

    def failed(self, goal: Goal, step: int, q) -> bool:
        """As task_frame's (`missed_grasp`): an opening too small shortly after the fingers closed holds nothing."""
        return missed_grasp(goal, step, q)

    @torch.no_grad()
    def home_goal(self, goal: Goal, q_start) -> Goal | None:
        """The keypoints seen and the arm joints measured (q_start) at the start of the episode, fingers open, as
        a one-row gated goal (the joints pin the posture that the keypoints alone cannot)."""
        if goal.aim is None:
            return None
        grip = torch.tensor([[0.0, 0.0, 0.0, OPEN]])
        q = None if q_start is None else torch.as_tensor(np.asarray(q_start), dtype=torch.float32)[None, :9]
        return Goal(goal.aim["z0"][None], q, 0, goal.total, grip, (0,))

    # --- the cost ------------------------------------------------------------------------------------------------

    def weights(self, steps: int, goal: Goal) -> torch.Tensor:
        """(steps, 2K + 2) weights of each keypoint's x and y terms, the opening term and the posture term at
        each plan step."""
        w = torch.nn.functional.softplus(self.log_w)
        if self.parameterisation == "weighted":
            return w.expand(steps, -1)
        index, total = goal.step_index(steps)
        if self.parameterisation == "time_dependent":
            return w[index.clamp(max=self.horizon - 1)]
        return rbf_basis(steps, self.centres, self.log_w.dtype, index, total) @ w

    def per_candidate(self, traj: Trajectory, goal: Goal) -> torch.Tensor:
        steps = traj.z.shape[1] - 1
        w = self.weights(steps, goal)
        k2 = 2 * self.k
        d = (traj.z[:, 1:, :, :2] - goal.per_step(steps)[..., :2]).pow(2).flatten(-2) / PX_SCALE ** 2  # (B, T, 2K)
        e_open = (finger_opening(traj.q[:, 1:]) - goal.grip_per_step(steps)[..., 3]).pow(2) / OPEN_SCALE ** 2
        c = (d * w[..., :k2]).sum((-1, -2)) + (e_open * w[..., k2]).sum(-1)
        if self.posture_weight and goal.q is not None:
            e_q = (traj.q[:, 1:, :7] - goal.joints_per_step(steps)[..., :7]).pow(2).sum(-1) / JOINT_SCALE ** 2
            c = c + self.posture_weight * (e_q * w[..., k2 + 1]).sum(-1)
        return c + self.action_weight * traj.du.pow(2).sum((-1, -2))

    def forward(self, traj: Trajectory, goal: Goal) -> torch.Tensor:
        return self.per_candidate(traj, goal).sum()

    @torch.no_grad()
    def trajectory_grad(self, traj: Trajectory, goal: Goal):
        """Closed form of forward()'s gradient w.r.t. (z, q, du) (checked against autograd in the tests): what the
        planner's hand-written reverse pass takes, without an autograd graph per Adam iteration."""
        steps = traj.z.shape[1] - 1
        w = self.weights(steps, goal)
        k2 = 2 * self.k
        gz = torch.zeros_like(traj.z)
        diff = traj.z[:, 1:, :, :2] - goal.per_step(steps)[..., :2]
        gz[:, 1:, :, :2] = 2 * diff * w[:, :k2].reshape(steps, self.k, 2) / PX_SCALE ** 2
        gq = torch.zeros_like(traj.q)
        g_open = 2 * (finger_opening(traj.q[:, 1:]) - goal.grip_per_step(steps)[..., 3]) * w[:, k2] / OPEN_SCALE ** 2
        gq[:, 1:, 7] = g_open
        gq[:, 1:, 8] = g_open
        if self.posture_weight and goal.q is not None:
            e = traj.q[:, 1:, :7] - goal.joints_per_step(steps)[..., :7]
            gq[:, 1:, :7] = 2 * self.posture_weight * e * w[:, k2 + 1, None] / JOINT_SCALE ** 2
        return gz, gq, 2 * self.action_weight * traj.du


@register_cost("keypoint_frame_weighted")
class KeypointFrameWeightedCost(KeypointFrameCost):
    """keypoint_frame with the paper's `weighted` parameterisation: one weight per keypoint and axis (and the
    opening and posture terms), the same at every step."""

    parameterisation = "weighted"


@register_cost("keypoint_frame_time_dependent")
class KeypointFrameTimeDependentCost(KeypointFrameCost):
    """keypoint_frame with the paper's `time_dependent` parameterisation: a weight per episode step (up to
    `horizon`, the last reused after), keypoint and axis."""

    parameterisation = "time_dependent"
