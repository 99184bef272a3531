"""The task-frame cost (ours): the demonstrated grasp-frame path, re-anchored on where the cube is seen.

Why: the paper's goal-distance costs compare keypoints with a demonstration shifted by each keypoint's own
start, which sends the gripper to where the *demo's* cube was; in image space a gripper 15 cm above the cube
also looks close to it. This cost scores the plan's *joints* through the robot's forward kinematics
(`visirl_description.kinematics`, from the URDF: what a real robot knows about itself) against a grasp-frame
path taken from the demonstration nearest in cube position and moved onto the cube seen in this episode:

- a **cube locator**, fitted once from the demonstrations without any privileged label: where the gripper
  was when the fingers began to close (forward kinematics of the demo's joints) is where that demo's cube
  was; a quadratic map from one keypoint's first-frame image position to that point (the keypoint chosen by
  leave-one-out error over the demos) then says where the cube is in a new episode's first image;
- a **target locator**, the same from where the fingers opened again (the release: over the target), fitted
  when the calibration episodes saw the target cube in different places (`target_fitted`; exploration data
  recorded with SimConfig.big_cube_jitter); otherwise the target is taken to stand where the demos' did;
- the demo's path in the **cube frame** until the grasp, blending linearly into the **target frame** by the
  release (the demo's path moved by where the target is seen minus where the demo's target was seen);
- with MpcConfig.track the controller re-locates both at every decision (visirl_planner.tracking) and
  re-aims the goal (`aim`);
- RBF-in-time weights (psi, learned by bi-level IRL) on three terms: grasp-point distance, finger opening,
  and the gripper's z axis pointing down.

Landmarks (grasp and release steps) come from the demo's finger opening (proprioception). No privileged
state is used at training or run time.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from visirl_planner.costs import Cost, Goal, Trajectory, register_cost, rbf_basis

POS_SCALE = 0.05
"""m: grasp-point errors are measured in units of 5 cm."""
OPEN_SCALE = 0.01
"""m: finger-opening errors in units of 1 cm."""
MISSED_OPENING = 0.03
"""m: fingers closer than this after closing at the grasp do not hold the cube (it is 5 cm wide)."""
OPEN = 0.08
"""m: the fingers' opening when open."""
RELEASE_HEIGHT = 0.02
"""m: at the release gate the grasp frame may be this much above the demo's release height."""
YAW_TOLERANCE = float(np.radians(8.0))
"""rad: at the grasp gate, with a yaw target, the hand's yaw must be this close to it (mod 90 deg)."""
TARGET_SPREAD = 0.02
"""m: the target locator is fitted only when the calibration's release points spread by more than this (std
norm): the target cube was seen in different places."""
_DOWN = (0.0, 0.0, -1.0)


def finger_opening(q: torch.Tensor) -> torch.Tensor:
    """(...,) m between the fingers from joint states (..., 9)."""
    return q[..., 7] + q[..., 8]


def landmarks(q: np.ndarray, length: int | None = None, drop: float = 0.01) -> tuple[int, int]:
    """(grasp step, release step) of a demonstration's joints (T, 9) at 5 Hz: the first step whose finger
    opening is `drop` below the start (the fingers began to close, the gripper is at the cube), and the first
    later step whose opening is `drop` above its minimum since (the fingers open over the target). Missing
    landmarks fall back to the last step."""
    q = np.asarray(q, dtype=np.float64)
    n = len(q) if length is None else int(length)
    o = q[:n, 7] + q[:n, 8]
    closing = np.nonzero(o < o[0] - drop)[0]
    tg = int(closing[0]) if len(closing) else n - 1
    low = np.minimum.accumulate(o[tg:]) if tg < n else o[-1:]
    opening = np.nonzero(o[tg:] > low + drop)[0]
    tr = tg + int(opening[0]) if len(opening) else n - 1
    return tg, max(tr, tg)


def frame_blend(demo_q: torch.Tensor) -> torch.Tensor:
    """(T,) per demo step: 1 until the grasp (the cube's frame), falling linearly to 0 by the release (the
    target's), from the landmarks of the demo's joints (T, 9)."""
    tg, tr = landmarks(demo_q.numpy())
    t = torch.arange(len(demo_q), dtype=torch.float32)
    beta = torch.clamp((tr - t) / max(tr - tg, 1), 0, 1)
    beta[: tg + 1] = 1.0
    return beta


def opening_targets(demo_q: torch.Tensor, demo_u: torch.Tensor | None = None) -> torch.Tensor:
    """(T,) m: the finger-opening target of each demo step: the demonstrator's finger *command* of the step
    before (demo_u (T, 8)) where given (plans roll the joints out as commanded, and a demo holding the cube
    measured 5 cm between its fingers while commanding them shut: the squeeze that holds it), else the measured
    opening."""
    opening = finger_opening(demo_q).clone()
    if demo_u is not None:
        opening[1:] = 2 * torch.as_tensor(demo_u, dtype=opening.dtype)[:-1, 7]
    return opening


def gate_rows(demo_q: torch.Tensor) -> tuple[int, ...]:
    """Rows of the goal (row r is demo step r + 1) where the controller should wait for the robot to arrive: the
    last step before the fingers close on the cube (grasp step - 1), and the last before they open over the
    target (release step - 1). Measured and commanded openings agree on these rows: the command of step t - 1 is
    the opening target of step t."""
    tg, tr = landmarks(demo_q.numpy())
    return tuple(sorted({tg - 2, tr - 2} - {-1, -2}))


def missed_grasp(goal, step: int, q) -> bool:
    """From two to four steps after the fingers were commanded shut at the grasp (goal steps grasp gate + 3 to
    + 5), their measured opening (q (9,)) says whether they hold the cube: below MISSED_OPENING they closed on
    nothing, or on its edge. (Fingers that stay open were seen carrying a cube wedged between them: not counted
    as failed.)"""
    if not goal.gates or not goal.gates[0] + 3 <= step <= goal.gates[0] + 5:
        return False
    return float(q[7] + q[8]) < MISSED_OPENING


def _quad(uv: torch.Tensor) -> torch.Tensor:
    u, v = uv[..., 0], uv[..., 1]
    return torch.stack([torch.ones_like(u), u, v, u * u, u * v, v * v], dim=-1)


def fit_locator(z0: torch.Tensor, target_xy: torch.Tensor, image_size: int, ridge: float = 1e-4,
                exclude: tuple[int, ...] = ()):
    """Choose the keypoint whose first-frame position best predicts `target_xy` (D, 2) m through a quadratic
    map (leave-one-out over the D demos; keypoints in `exclude` are not chosen) and fit the map on all of them.
    Returns (k, weights (6, 2), LOO mean error in m per keypoint (K,))."""
    z0 = torch.as_tensor(z0, dtype=torch.float64)
    y = torch.as_tensor(target_xy, dtype=torch.float64)
    d, k = z0.shape[:2]
    if d < 3:
        raise ValueError(f"the cube locator needs at least 3 demonstrations, got {d}")
    eye = ridge * torch.eye(6, dtype=torch.float64)
    loo = torch.empty(k, dtype=torch.float64)
    for j in range(k):
        x = _quad(z0[:, j, :2] / image_size)
        errs = []
        for i in range(d):
            keep = torch.arange(d) != i
            w = torch.linalg.solve(x[keep].T @ x[keep] + eye, x[keep].T @ y[keep])
            errs.append(torch.linalg.norm(x[i] @ w - y[i]))
        loo[j] = torch.stack(errs).mean()
    best = int(torch.where(torch.isin(torch.arange(k), torch.tensor(exclude, dtype=torch.long)),
                           torch.full_like(loo, float("inf")), loo).argmin())
    x = _quad(z0[:, best, :2] / image_size)
    w = torch.linalg.solve(x.T @ x + eye, x.T @ y)
    return best, w.float(), loo.float()


@register_cost("task_frame")
class TaskFrameCost(Cost):
    """Sum over plan steps of w_pos(t) |p(q_t) - g_t|^2 / (5 cm)^2 + w_open(t) (o(q_t) - o*_t)^2 / (1 cm)^2 +
    w_down(t) |z_axis(q_t) - down|^2, plus a small action penalty; p, z_axis by forward kinematics, o the
    finger opening, (g, o*) the goal's grasp-frame targets (`Goal.grip`). Each w is softplus of J RBFs over
    normalised episode time (psi). See the module docstring for the goal and the cube locator."""

    joint_rollout = "commanded"
    """Plans roll the joints out as commanded (visirl_planner.mpc.CommandedJoints): this cost scores joints."""
    needs_demo_joints = True
    scores = ("joints", "forward_kinematics")
    """It scores planned joints through the robot's forward kinematics: not a keypoint-space cost."""
    uses_keypoints = False
    """It scores planned joints only, so the run-time planner need not predict keypoints (IRL still does: its
    loss is on them)."""
    """Its goals come from the demonstrations' joints (and commands), not from their keypoints alone."""

    def __init__(self, num_keypoints: int, centres: int = 5, action_weight: float = 1e-3, image_size: int = 64):
        super().__init__()
        from visirl_description.kinematics import PandaFK

        self.k = num_keypoints
        self.centres = int(centres)
        self.action_weight = float(action_weight)
        self.image_size = int(image_size)
        self.fk = PandaFK()
        # psi: (J, 3) RBF weights of the position, opening and pointing-down terms, before softplus: 0.02, 0.02,
        # 0.0088. Small, so that the paper's inner step (alpha = 0.01 from u = 0) is not saturated by the action
        # bounds at the start (a saturated step has no gradient in psi); the ratios are what a scale-free
        # (Adam) planner sees.
        self.log_w = nn.Parameter(torch.tensor([[-3.902, -3.902, -4.729]]).repeat(self.centres, 1))
        self.register_buffer("locator_k", torch.zeros((), dtype=torch.long))
        self.register_buffer("locator_w", torch.zeros(6, 2))
        self.register_buffer("locator_loo", torch.zeros(num_keypoints))
        self.register_buffer("target_k", torch.zeros((), dtype=torch.long))
        self.register_buffer("target_w", torch.zeros(6, 2))
        self.register_buffer("target_loo", torch.zeros(num_keypoints))
        self.register_buffer("target_fitted", torch.zeros(()))
        """1 when the target locator was fitted (the calibration saw the target move), else 0."""
        self.register_buffer("down", torch.tensor(_DOWN), persistent=False)

    def load_state_dict(self, state_dict, strict: bool = True):
        """As nn.Module's; a checkpoint from before the target locator (no target_* entries) loads with the
        target locator unfitted."""
        state = dict(state_dict)
        for name in ("target_k", "target_w", "target_loo", "target_fitted"):
            state.setdefault(name, getattr(self, name).clone())
        return super().load_state_dict(state, strict)

    # --- the cube locator and the goals ---------------------------------------------------------------------

    @torch.no_grad()
    def prepare(self, demos_z, demos_q, image_size: int, calibration=None) -> None:
        """Fit the cube locator on the demonstrations and the `calibration` episodes (DemoBatch; e.g. the
        exploration data, whose noisy expert also grasps): the grasp points by forward kinematics, where the
        fingers began to close. Calibration episodes without a grasp are left out."""
        self.image_size = int(image_size)
        z0, grasp = demos_z[:, 0], self.grasp_points(demos_q)
        if calibration is not None and len(calibration.names):
            steps = [landmarks(q.numpy(), n)[0] for q, n in zip(calibration.q, calibration.lengths)]
            keep = [i for i, n in enumerate(calibration.lengths) if steps[i] < n - 1]
            if keep:
                z0 = torch.cat([z0, calibration.z[keep, 0]])
                grasp = torch.cat([grasp, torch.stack([self.fk(calibration.q[i, steps[i]])[0] for i in keep])])
        self.calibration_episodes = len(z0)
        k, w, loo = fit_locator(z0, grasp[:, :2], image_size)
        self.locator_k.fill_(k)
        self.locator_w.copy_(w)
        self.locator_loo.copy_(loo)
        self._prepare_target(demos_z, demos_q, calibration)

    @torch.no_grad()
    def _prepare_target(self, demos_z, demos_q, calibration) -> None:
        """The target locator from the release points (forward kinematics where the fingers opened over the
        target) of the demos and calibration episodes that released; used only when those points spread by
        more than TARGET_SPREAD (the target moved between episodes: a map fitted to one place says nothing
        about others) and the best keypoint's leave-one-out error is at most half that spread (it follows the
        target)."""
        zs, qs, ns = [demos_z], [demos_q], [demos_q.shape[1]] * len(demos_q)
        if calibration is not None and len(calibration.names):
            zs.append(calibration.z)
            qs.append(calibration.q)
            ns += list(calibration.lengths)
        z, q = torch.cat([x[:, 0] for x in zs]), [row for x in qs for row in x]
        keep, points = [], []
        for i, (qi, n) in enumerate(zip(q, ns)):
            tg, tr = landmarks(qi.numpy(), n)
            if tg < tr < n - 1:
                keep.append(i)
                points.append(self.fk(qi[tr])[0][:2])
        self.target_fitted.zero_()
        self.release_episodes = len(keep)
        if len(keep) < 6:
            return
        points = torch.stack(points)
        self.target_spread = float(points.std(0).norm())
        if self.target_spread < TARGET_SPREAD:
            return
        # not the cube's keypoint: where the demos released can correlate with where they grasped
        k, w, loo = fit_locator(z[keep], points, self.image_size, exclude=(int(self.locator_k),))
        self.target_k.fill_(k)
        self.target_w.copy_(w)
        self.target_loo.copy_(loo)
        # a keypoint that follows the target explains most of the spread; none does: not seen
        self.target_fitted.fill_(float(loo[k] <= 0.5 * self.target_spread))

    @torch.no_grad()
    def grasp_points(self, demos_q: torch.Tensor) -> torch.Tensor:
        """(D, 3) grasp-frame position of each demo at its grasp step."""
        return torch.stack([self.fk(q[landmarks(q.numpy())[0]])[0] for q in demos_q])

    @torch.no_grad()
    def locate(self, z0: torch.Tensor) -> torch.Tensor:
        """(…, 2) m: the cube's xy from keypoints (…, K, 3) (on the ground: before it is grasped)."""
        uv = torch.as_tensor(z0, dtype=torch.float32)[..., int(self.locator_k), :2] / self.image_size
        return _quad(uv) @ self.locator_w

    @property
    def sees_target(self) -> bool:
        """Whether the target locator was fitted (see `_prepare_target`)."""
        return bool(self.target_fitted > 0)

    @torch.no_grad()
    def locate_target(self, z: torch.Tensor) -> torch.Tensor | None:
        """(…, 2) m: where the grasp frame released over the target, from keypoints (…, K, 3); None when the
        target locator was not fitted."""
        if not self.sees_target:
            return None
        uv = torch.as_tensor(z, dtype=torch.float32)[..., int(self.target_k), :2] / self.image_size
        return _quad(uv) @ self.target_w

    @torch.no_grad()
    def grip_targets(self, demo_q: torch.Tensor, shift_xy: torch.Tensor, demo_u: torch.Tensor | None = None,
                     target_shift: torch.Tensor | None = None) -> torch.Tensor:
        """(T, 4) grasp-frame targets of one demo (T, 9), moved by shift_xy (2,) until the grasp and blending
        into the demo's own path moved by target_shift (2,; default none: the world frame) by the release. The opening target of step t >= 1 is the
        demonstrator's finger *command* of step t - 1 (demo_u (T, 8)) where given: plans roll the joints out
        as commanded, and a demo holding the cube measured 5 cm between its fingers while commanding them shut
        (the squeeze that holds it); without demo_u, the measured opening."""
        p, _ = self.fk(demo_q)
        beta = frame_blend(demo_q)
        p = p.clone()
        after = torch.zeros(2) if target_shift is None else torch.as_tensor(target_shift, dtype=p.dtype)
        p[:, :2] += beta[:, None] * shift_xy[None] + (1 - beta)[:, None] * after[None]
        return torch.cat([p, opening_targets(demo_q, demo_u)[:, None]], dim=-1)

    gate_rows = staticmethod(gate_rows)

    @torch.no_grad()
    def demo_goal(self, demos_z, demos_q, demos_u=None) -> Goal:
        grip = torch.stack([self.grip_targets(q, torch.zeros(2), None if demos_u is None else demos_u[i])
                            for i, q in enumerate(demos_q)])
        return Goal(demos_z[:, 1:], total=demos_z.shape[1] - 1, grip=grip[:, 1:])

    @torch.no_grad()
    def episode_goal(self, demos_z, demos_q, z0, demos_u=None) -> Goal:
        """The demo whose grasp point is nearest the cube located in z0, its path moved onto that cube (and,
        after the grasp, onto the target located in z0 when the target locator is fitted), with gates at its
        grasp and release."""
        z0 = torch.as_tensor(z0, dtype=torch.float32)
        cube = self.locate(z0)
        grasp = self.grasp_points(demos_q)[:, :2]
        d = int(((grasp - cube) ** 2).sum(-1).argmin())
        target = self.locate_target(z0)
        aim = {"demo_q": demos_q[d], "demo_u": None if demos_u is None else demos_u[d], "grasp": grasp[d],
               "demo_target": self.locate_target(demos_z[d, 0]), "demo_z": demos_z[d], "z0": z0}
        return self.aim(Goal(torch.zeros(1, self.k, 3), aim=aim), cube, target)

    @torch.no_grad()
    def aim(self, goal: Goal, cube_xy, target_xy=None, yaw: float | None = None, yaw_weight: float = 0.0) -> Goal:
        """The goal `goal` (built by episode_goal) re-aimed at a cube seen at cube_xy (2,) m and a target seen
        at target_xy (2,) m (None: where the demo's was); with `yaw` (rad, the cube's yaw seen by the wrist
        camera) and yaw_weight > 0 the rows until the grasp also ask for the hand's yaw to match it mod 90 deg
        (the fingers square on the cube's faces)."""
        a = goal.aim
        cube = torch.as_tensor(cube_xy, dtype=torch.float32)
        shift_t = None
        if target_xy is not None and a["demo_target"] is not None:
            shift_t = torch.as_tensor(target_xy, dtype=torch.float32) - a["demo_target"]
        grip = self.grip_targets(a["demo_q"], cube - a["grasp"], a["demo_u"], shift_t)
        rel = Goal.relative(a["demo_z"], a["z0"]).z
        aim = {**a, "cube": cube, "target": None if target_xy is None else torch.as_tensor(target_xy).float(),
               "yaw": yaw}
        yaws = None
        if yaw is not None and yaw_weight > 0:
            tg, _tr = landmarks(a["demo_q"].numpy())
            yaws = torch.full((len(a["demo_q"]) - 1,), float("nan"))
            yaws[: max(tg, 1)] = float(yaw)  # rows 0 .. tg - 1 are demo steps 1 .. tg: until the fingers close
        return Goal(rel[1:], None, 0, len(a["demo_q"]) - 1, grip[1:], self.gate_rows(a["demo_q"]), yaws,
                    float(yaw_weight) if yaws is not None else 0.0, aim)

    def hold(self, goal: Goal, step: int, q, tolerance: float, z=None) -> int | None:
        """The gate row `step` would plan past while the grasp frame (forward kinematics of q) has not arrived:
        at the grasp, farther than `tolerance` from the row's target; at the release (the last of two gates),
        farther than `tolerance` in xy or more than RELEASE_HEIGHT above it (the cube in the hand may rest on
        the target above the height the demo let go at, which depends on where the demo held its cube). With a
        yaw target at the grasp, the hand's yaw must also be within YAW_TOLERANCE of it (mod 90 deg). z (the keypoints
        seen now) is not used: the grasp frame comes from the joints."""
        if step not in goal.gates or goal.grip is None:
            return None
        with torch.no_grad():
            p, _ = self.fk(torch.as_tensor(np.asarray(q), dtype=torch.float32))
        err = p - goal.grip[step, :3]
        if len(goal.gates) > 1 and step == goal.gates[-1]:
            arrived = float(err[:2].norm()) <= tolerance and float(err[2]) <= RELEASE_HEIGHT
        else:
            arrived = float(err.norm()) <= tolerance
            if arrived and goal.yaw is not None and bool(torch.isfinite(goal.yaw[step])):
                with torch.no_grad():
                    hand = float(self.fk.yaw(torch.as_tensor(np.asarray(q), dtype=torch.float32)))
                off = (hand - float(goal.yaw[step]) + np.pi / 4) % (np.pi / 2) - np.pi / 4
                arrived = abs(off) <= YAW_TOLERANCE  # and the fingers square on the cube
        return None if arrived else step

    def failed(self, goal: Goal, step: int, q) -> bool:
        """`missed_grasp`: the fingers closed on nothing, or on the cube's edge."""
        return missed_grasp(goal, step, q)

    @torch.no_grad()
    def home_goal(self, goal: Goal, q_start) -> Goal:
        """The grasp frame where the episode started, fingers open, as a one-row goal whose row is a gate (so
        `hold` says when the robot is back); weighted as the start of the episode."""
        p, _ = self.fk(torch.as_tensor(np.asarray(q_start), dtype=torch.float32))
        grip = torch.cat([p, torch.tensor([OPEN])])[None]
        return Goal(torch.zeros(1, self.k, 3), None, 0, goal.total, grip, (0,))

    # --- the cost -------------------------------------------------------------------------------------------

    def weights(self, steps: int, goal: Goal) -> torch.Tensor:
        """(steps, 3) weights of the position, opening and pointing-down terms at each plan step."""
        basis = rbf_basis(steps, self.centres, self.log_w.dtype, *goal.step_index(steps))
        return basis @ torch.nn.functional.softplus(self.log_w)

    def terms(self, traj: Trajectory, goal: Goal) -> torch.Tensor:
        """(B, T, 3) the unweighted position, opening and pointing-down errors of plan steps 1..T."""
        return self._terms(traj, goal)[0]

    def _terms(self, traj: Trajectory, goal: Goal) -> tuple[torch.Tensor, torch.Tensor | None]:
        """terms, and (B,) the yaw term summed over the plan (None without yaw targets): yaw_weight x
        (1 - cos 4 (hand yaw - target)) / 2 where the goal sets a target, zero when the fingers are square on
        the cube's faces (any multiple of 90 deg)."""
        steps = traj.q.shape[1] - 1
        q = traj.q[:, 1:]
        frame = self.fk.frame(q)
        pos, axis = frame[..., :3, 3], frame[..., :3, 2]
        g = goal.grip_per_step(steps)
        e_pos = (pos - g[..., :3]).pow(2).sum(-1) / POS_SCALE ** 2
        e_open = (finger_opening(q) - g[..., 3]).pow(2) / OPEN_SCALE ** 2
        e_down = (axis - self.down.to(q.dtype)).pow(2).sum(-1)
        e_yaw = None
        if goal.yaw is not None and goal.yaw_weight > 0:
            target = goal.yaw_per_step(steps).to(q.dtype)
            on = torch.isfinite(target)
            if bool(on.any()):
                from visirl_description.kinematics import frame_yaw

                hand = frame_yaw(frame)
                err = 0.5 * (1 - torch.cos(4 * (hand - torch.where(on, target, torch.zeros_like(target)))))
                e_yaw = goal.yaw_weight * (err * on).sum(-1)
        return torch.stack([e_pos, e_open, e_down], dim=-1), e_yaw

    def per_candidate(self, traj: Trajectory, goal: Goal) -> torch.Tensor:
        steps = traj.q.shape[1] - 1
        terms, e_yaw = self._terms(traj, goal)
        c = (terms * self.weights(steps, goal)).sum((-1, -2))
        if e_yaw is not None:
            c = c + e_yaw
        return c + self.action_weight * traj.du.pow(2).sum((-1, -2))

    def forward(self, traj: Trajectory, goal: Goal) -> torch.Tensor:
        return self.per_candidate(traj, goal).sum()
