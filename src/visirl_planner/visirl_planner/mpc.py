"""Visual MPC in keypoint space (torch, no rclpy): planners and the receding-horizon controller.

`GradientMPC` is the paper's Algorithm 1 inner loop: from u_init (0 or a warm start) take N gradient steps
of size alpha on the action sequence u_1..T through the differentiable rollout of the learned dynamics,
projecting onto the action bounds after each step. `optimize(..., create_graph=True)` keeps the graph of
those steps, so an outer loss can be differentiated through them (bi-level IRL). `CEMPlanner` (the
cross-entropy method) is the sampling planner behind the same `plan()` interface, for comparison.

Actions are what the dynamics model is driven by (DynamicsConfig.actions): commands relative to the current
joints (see visirl_dynamics.data), bounded by MpcConfig.max_joint_step / max_finger_step, or end-effector
actions in [-1, 1]^5 (visirl_description.actions: grasp-frame step, yaw, finger opening). `MpcController` turns
the first planned action into an absolute joint-position command within the joint limits: the joints plus the
relative command, or the robot's IK of the end-effector action (ActionSpace.command).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from visirl_planner.config import MpcConfig
from visirl_planner.costs import Cost, Goal, Trajectory


@dataclass
class PlanState:
    """Batched start states: z (B, K, 3) px, q (B, 9), q_prev (B, 9)."""

    z: torch.Tensor
    q: torch.Tensor
    q_prev: torch.Tensor

    @staticmethod
    def single(z, q, q_prev) -> "PlanState":
        t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)[None]  # noqa: E731
        return PlanState(t(z), t(q), t(q_prev))


@dataclass
class PlanResult:
    du: torch.Tensor  # (B, T, 8) planned relative commands
    trajectory: Trajectory  # predicted rollout under du
    cost: torch.Tensor  # (B,) cost of the plan
    seconds: float


def plans_cartesian(dynamics) -> bool:
    """Whether `dynamics` is driven by end-effector actions (DynamicsConfig.actions "cartesian")."""
    return getattr(getattr(dynamics, "cfg", None), "actions", "joint") == "cartesian"


def action_bounds(cfg: MpcConfig, dynamics=None) -> torch.Tensor:
    """The symmetric bound of each planned action: 1 for end-effector actions (the action space's own range),
    max_joint_step / max_finger_step for relative joint commands."""
    if plans_cartesian(dynamics):
        from visirl_description.actions import ActionSpace

        return torch.ones(ActionSpace.dim)
    return torch.tensor([cfg.max_joint_step] * 7 + [cfg.max_finger_step])


class Planner:
    def __init__(self, dynamics, config: MpcConfig):
        self.dynamics = dynamics
        self.cfg = config
        self.bounds = action_bounds(config, dynamics)
        self.action_dim = len(self.bounds)

    def rollout(self, state: PlanState, du: torch.Tensor) -> Trajectory:
        z, q = self.dynamics.rollout(state.z, state.q, state.q_prev, du)
        return Trajectory(z, q, du, self.dynamics.cfg.image_size)

    def initial(self, state: PlanState, u_init: torch.Tensor | None) -> torch.Tensor:
        b, t, n = state.q.shape[0], self.cfg.horizon, self.action_dim
        if u_init is None:
            return torch.zeros(b, t, n, dtype=state.q.dtype)
        bounds = self.bounds.to(state.q.dtype)
        return torch.clamp(u_init.detach().to(state.q.dtype).reshape(b, t, n), -bounds, bounds)

    def plan(self, state: PlanState, cost: Cost, goal: Goal, u_init: torch.Tensor | None = None) -> PlanResult:
        raise NotImplementedError


class GradientMPC(Planner):
    """N steps of (projected) gradient descent or Adam on u_1..T through the learned rollout."""

    def gradient(self, state: PlanState, cost: Cost, goal: Goal, du: torch.Tensor, create_graph: bool) -> torch.Tensor:
        """d cost / d du. Without create_graph, through the dynamics' hand-written reverse mode when it has one
        (rollout_cached / rollout_vjp: same numbers, no autograd graph of the rollout)."""
        if create_graph or getattr(self.dynamics, "rollout_vjp", None) is None:
            if not du.requires_grad:
                du = du.detach().requires_grad_(True)
            (g,) = torch.autograd.grad(cost(self.rollout(state, du), goal), du, create_graph=create_graph)
            return g
        z, q, cache = self.dynamics.rollout_cached(state.z, state.q, state.q_prev, du.detach())
        gz, gq, gu = cost.trajectory_grad(Trajectory(z, q, du.detach(), self.dynamics.cfg.image_size), goal)
        g = self.dynamics.rollout_vjp(cache, torch.zeros_like(z) if gz is None else gz,
                                      torch.zeros_like(q) if gq is None else gq)
        return g if gu is None else g + gu

    def optimize(self, state: PlanState, cost: Cost, goal: Goal, u_init: torch.Tensor | None = None,
                 create_graph: bool = False) -> torch.Tensor:
        """The optimised (B, T, 8) actions; with create_graph they are a differentiable function of the
        cost's parameters (and of the start state), through all N inner steps."""
        cfg, bounds = self.cfg, self.bounds.to(state.q.dtype)
        du = self.initial(state, u_init)
        if create_graph:
            du.requires_grad_(True)
        m = v = None
        for i in range(cfg.iterations):
            lr = cfg.lr * (cfg.iterations - i) / cfg.iterations if cfg.lr_decay else cfg.lr
            g = self.gradient(state, cost, goal, du, create_graph)
            if cfg.optimizer == "gd":
                step = lr * g
            elif cfg.optimizer == "ngd":  # each plan's sequence moves lr in RMS, whatever the cost's scale
                step = lr * g / torch.sqrt(g.pow(2).mean(tuple(range(1, g.ndim)), keepdim=True) + 1e-16)
            else:  # Adam (beta 0.9, 0.999), written out so that it stays differentiable; bias corrections as floats
                m = 0.1 * g if m is None else torch.lerp(m, g, 0.1)
                v = 0.001 * g * g if v is None else torch.lerp(v, g * g, 0.001)
                scale = lr * math.sqrt(1 - 0.999 ** (i + 1)) / (1 - 0.9 ** (i + 1))
                step = scale * m / torch.sqrt(v + 1e-16)
            du = torch.clamp(du - step, -bounds, bounds)
            if not create_graph:
                du = du.detach()
        return du if create_graph else du.detach()

    def plan(self, state: PlanState, cost: Cost, goal: Goal, u_init: torch.Tensor | None = None) -> PlanResult:
        t0 = time.perf_counter()
        du = self.optimize(state, cost, goal, u_init)
        with torch.no_grad():
            traj = self.rollout(state, du)
            c = cost.per_candidate(traj, goal)
        return PlanResult(du, traj, c, time.perf_counter() - t0)


class CEMPlanner(Planner):
    """Cross-entropy method: sample `population` sequences, refit a diagonal Gaussian to the `elites`."""

    def __init__(self, dynamics, config: MpcConfig):
        super().__init__(dynamics, config)
        self.gen = torch.Generator().manual_seed(config.seed)

    @torch.no_grad()
    def plan(self, state: PlanState, cost: Cost, goal: Goal, u_init: torch.Tensor | None = None) -> PlanResult:
        t0 = time.perf_counter()
        cfg, bounds = self.cfg, self.bounds
        b, t, p, n = state.q.shape[0], cfg.horizon, cfg.population, self.action_dim
        mean = self.initial(state, u_init)
        std = (cfg.init_std * bounds).expand(b, t, n).clone()
        rep = lambda x: x.repeat_interleave(p, 0)  # noqa: E731
        big = PlanState(rep(state.z), rep(state.q), rep(state.q_prev))
        best_du, best_c = mean.clone(), torch.full((b,), float("inf"))
        for _ in range(cfg.iterations):
            noise = torch.randn(b, p, t, n, generator=self.gen)
            du = torch.clamp(mean[:, None] + std[:, None] * noise, -bounds, bounds)
            du[:, 0] = mean  # keep the current mean among the candidates
            c = cost.per_candidate(self.rollout(big, du.reshape(b * p, t, n)), goal).reshape(b, p)
            order = c.argsort(dim=1)[:, : cfg.elites]
            elite = torch.gather(du, 1, order[:, :, None, None].expand(-1, -1, t, n))
            mean, std = elite.mean(1), elite.std(1).clamp_min(1e-3 * float(bounds.min()))
            top = c.gather(1, order[:, :1])[:, 0]
            better = top < best_c
            best_c = torch.where(better, top, best_c)
            best_du[better] = elite[better, 0]
        traj = self.rollout(state, best_du)
        return PlanResult(best_du, traj, cost.per_candidate(traj, goal), time.perf_counter() - t0)


class CommandedJoints:
    """A dynamics model whose planned joints follow the commands exactly (q_t+1 = q_t + du_t, both fingers
    moving by the finger command), within the joint limits that commands are clamped to; its keypoints still
    predicted by the model. A position-controlled arm reaches a 0.2 s command within the step; the model's
    learned joint correction on top of that is what a planner scoring joints in Cartesian space exploited
    (planned 1 cm from the goal, 10 cm off in the sim). A joint at its limit passes no gradient to its
    command, so the plan moves the others instead of pushing it further (a plan that did, with the
    absolute warm start, pushed joint 2 past its limit and let the gripper drift 9 cm from the grasp).

    With `keypoints=False` the model is not run: the planned keypoints stay those seen now (for costs that
    score joints only, `Cost.uses_keypoints`; a third less time per replan)."""

    def __init__(self, dynamics, keypoints: bool = True):
        from visirl_description.panda import COMMAND_LOWER, COMMAND_UPPER

        self.keypoints = bool(keypoints)
        self.model = dynamics
        if self.keypoints and not hasattr(dynamics, "rollout_vjp"):
            self.rollout_vjp = None  # a model without a hand-written reverse pass: planners use autograd
        self.cfg = dynamics.cfg
        self.lower = torch.as_tensor(np.concatenate([COMMAND_LOWER, COMMAND_LOWER[7:]]))
        self.upper = torch.as_tensor(np.concatenate([COMMAND_UPPER, COMMAND_UPPER[7:]]))

    def rollout(self, z0, q0, q_prev0, du):
        if self.keypoints:
            z, _ = self.model.rollout(z0, q0, q_prev0, du)
        else:
            z = z0[:, None].expand(-1, du.shape[1] + 1, -1, -1)
        return z, self._joints(q0, du)[0]

    def _joints(self, q0, du):
        """(q (B, H+1, 9), free (B, H, 9) or None): the joints as commanded, clamped to the limits at each step,
        and where the clamp let the step through (its gradient); None: everywhere (no joint reached a limit:
        one cumulative sum instead of a loop over the steps)."""
        step = torch.cat([du, du[..., 7:8]], dim=-1)
        lower, upper = self.lower.to(q0.dtype), self.upper.to(q0.dtype)
        if not torch.is_grad_enabled():
            raw = q0[:, None] + torch.cumsum(step, 1)
            if bool(((raw >= lower) & (raw <= upper)).all()):
                return torch.cat([q0[:, None], raw], 1), None
        qs, free = [q0], []
        for t in range(du.shape[1]):
            raw = qs[-1] + step[:, t]
            free.append((raw >= lower) & (raw <= upper))
            qs.append(torch.clamp(raw, lower, upper))
        return torch.stack(qs, dim=1), torch.stack(free, dim=1)

    @torch.no_grad()
    def rollout_cached(self, z0, q0, q_prev0, du):
        """rollout() without autograd, keeping what `rollout_vjp` needs (the model's own cache for the
        keypoints, when they are predicted): (z, q, cache)."""
        if self.keypoints:
            z, _, model_cache = self.model.rollout_cached(z0, q0, q_prev0, du)
        else:
            z, model_cache = z0[:, None].expand(-1, du.shape[1] + 1, -1, -1), None
        q, free = self._joints(q0, du)
        return z, q, (model_cache, free)

    @torch.no_grad()
    def rollout_vjp(self, cache, grad_z: torch.Tensor, grad_q: torch.Tensor) -> torch.Tensor:
        """d(scalar)/d(du) (B, H, 8) from its gradients w.r.t. the rollout's z and q: the model's reverse pass
        for the keypoints, and for the joints q_t+1 = clamp(q_t + step_t) backwards (the finger command moves
        both fingers)."""
        model_cache, free = cache
        if free is None:  # no clamp: each step's command moves every later joint state
            g = grad_q[:, 1:].flip(1).cumsum(1).flip(1)
        else:
            steps = free.shape[1]
            lam = torch.zeros_like(grad_q[:, 0])
            g_step = [None] * steps
            for t in range(steps - 1, -1, -1):
                lam = (lam + grad_q[:, t + 1]) * free[:, t]
                g_step[t] = lam
            g = torch.stack(g_step, 1)
        out = torch.cat([g[..., :7], g[..., 7:8] + g[..., 8:9]], dim=-1)
        if model_cache is not None:
            b, h1 = grad_z.shape[:2]
            out = out + self.model.rollout_vjp(model_cache, grad_z, grad_z.new_zeros(b, h1, 9))
        return out


def joint_rollout(dynamics, cost, choice: str = "auto", keypoints: bool = True):
    """The dynamics a planner rolls out: the model itself ('model'), CommandedJoints ('commanded'), or what
    the cost asks for ('auto': its `joint_rollout` attribute, default 'model'). keypoints=False lets
    CommandedJoints skip the model where the cost does not read planned keypoints (`Cost.uses_keypoints`)."""
    if choice == "auto":
        choice = getattr(cost, "joint_rollout", "model")
    if choice != "commanded" or plans_cartesian(dynamics):  # an end-effector action commands no joint directly
        return dynamics
    return CommandedJoints(dynamics, keypoints=keypoints or getattr(cost, "uses_keypoints", True))


def make_planner(dynamics, config: MpcConfig) -> Planner:
    return {"gradient": GradientMPC, "cem": CEMPlanner}[config.planner](dynamics, config)


class MpcController:
    """Receding horizon: each `act()` replans from the current keypoints and joints and returns the first
    action as an absolute command (8,), clamped to the joint limits. The previous plan, shifted by one
    step, warm-starts the next (`warm_start_commands`: its first step re-aimed at the previous plan's next
    absolute command, from the joints measured now). The goal's step t is compared with plan step 1 of the
    replan at time t.

    Phase stopping (as in movement primitives): where the goal has gates (`Goal.gates`) and the cost's `hold`
    says the robot has not arrived at one, the goal waits there (its later rows are cut off) instead of running
    on with the clock, for at most `max_hold` steps per gate. `held` counts the steps waited, so the goal step
    is the episode step minus `held`.

    Retries: given `regoal` (a function from the keypoints seen now to a new goal, e.g. the cost's
    `episode_goal` over the demonstrations), when the cost says the attempt has failed (`Cost.failed`) the
    controller goes back to the start pose (`Cost.home_goal`), and once there (or after `retry_return_steps`)
    makes a new goal from what it sees and starts it from its first step; at most `max_retries` times per
    episode."""

    def __init__(self, dynamics, cost: Cost, config: MpcConfig, goal: Goal | None = None):
        from visirl_description.panda import COMMAND_LOWER, COMMAND_UPPER

        from visirl_planner.costs import EnsembleDisagreement, WithinData

        from visirl_description.cameras import WristCamera

        self.cfg = config
        self.wrist_camera = WristCamera()  # the wrist camera's calibration (assign another for other mounts)
        self.base_cost = cost  # the cost itself (below it may be wrapped): its `aim` and locators for tracking
        self.planner = make_planner(joint_rollout(dynamics, cost, config.joint_rollout, keypoints=False), config)
        if config.within_data_weight > 0 and hasattr(dynamics, "in_mean"):
            cost = WithinData(cost, dynamics, config.within_data_weight, config.within_data_sigma)
        if config.disagreement_weight > 0 and hasattr(dynamics, "step_members"):
            cost = EnsembleDisagreement(cost, dynamics, config.disagreement_weight)
        self.cost = cost
        self.goal = goal
        self.lower, self.upper = COMMAND_LOWER, COMMAND_UPPER
        self.actions = None  # end-effector actions: the robot's IK turns them into commands
        if plans_cartesian(dynamics):
            from visirl_description.actions import ActionSpace

            self.actions = ActionSpace()
        self.reset()

    def reset(self, goal: Goal | None = None, regoal=None) -> None:
        if goal is not None:
            self.goal = goal
        self.regoal = regoal
        self.retries = 0
        self.returning: tuple[Goal, int] | None = None  # (goal back to the start pose, step the return began)
        self.q_start: np.ndarray | None = None
        self.t = 0  # episode step (5 Hz) of the next replan
        self.held = 0  # steps waited at gates so far
        self.waited: dict[int, int] = {}  # per gate row
        self.holding: int | None = None  # the gate row waited at in the last replan
        self.q_prev: np.ndarray | None = None
        self.last: PlanResult | None = None
        self.tracker = None  # visirl_planner.tracking.SceneTracker of this episode (MpcConfig.track)
        self.reapproaches = 0  # times the goal went back up because the cube moved (MpcConfig.reapproach_height)
        self.rising: tuple[int, float, int] | None = None  # (goal row, hand height to reach, last step) then
        self._tracked: Goal | None = None  # the goal the tracker's estimates belong to

    @property
    def follows_progress(self) -> bool:
        """Whether the goal moves on with the scene's progress along it (costs with `progress`, points_frame)
        instead of with the clock and gates."""
        return hasattr(self.base_cost, "progress") and self.goal is not None and bool(self.goal.aim) \
            and "progress" in self.goal.aim

    @property
    def tracks(self) -> bool:
        """Whether this controller re-aims its goal at every decision (MpcConfig.track, a cost with `aim`)."""
        return self.cfg.track and hasattr(self.base_cost, "aim")

    def _track(self, z: np.ndarray, q: np.ndarray, wrist: np.ndarray | None = None) -> None:
        """MpcConfig.track: re-locate the cube (until the fingers close on it) and the target in z, and the
        cube's yaw in the wrist image when given, and re-aim the goal when an estimate changed (see
        visirl_planner.tracking)."""
        aim = self.goal.aim
        if aim is None or "cube" not in aim:
            return
        cost = self.base_cost
        if self.tracker is None:
            from visirl_planner.tracking import SceneTracker

            c = self.cfg
            self.tracker = SceneTracker(lambda z: cost.locate(torch.as_tensor(z)).numpy(),
                                        lambda z: (None if (t := cost.locate_target(torch.as_tensor(z))) is None
                                                   else t.numpy()),
                                        c.track_clear_radius, c.track_gate, c.track_agree, c.track_smoothing,
                                        target_clear_radius=c.track_target_clear_radius,
                                        target_moves=c.track_target_moves)
        if self.goal is not self._tracked:  # a new goal (the episode's first, or a retry's): start from it
            self.tracker.reset(aim["cube"].numpy(), None if aim.get("target") is None else aim["target"].numpy())
        with torch.no_grad():
            frame = cost.fk.frame(torch.as_tensor(q, dtype=torch.float32)).numpy()  # the grasp frame, once
        hand = frame[:3, 3]
        grasping = not self.goal.gates or self.goal_step <= self.goal.gates[0]
        yaw = wrist_xy = None
        if wrist is not None and grasping:
            from visirl_description.cameras import world_yaw
            from visirl_perception.wrist_cube import centroid, image_angle
            from visirl_description.kinematics import frame_yaw

            angle, _pixels = image_angle(wrist)
            if angle is not None:
                yaw = world_yaw(angle, float(frame_yaw(frame)))
                if self.cfg.wrist_position:
                    uv, _pixels = centroid(wrist)
                    wrist_xy = self.wrist_camera.ground_point(frame, uv, wrist.shape[0], self.wrist_camera.cube_plane)
        jumps = self.tracker.cube.stats.jumps
        if self.tracker.update(z, hand, cube=grasping, yaw=yaw, wrist=wrist is not None,
                               wrist_xy=wrist_xy):
            tr = self.tracker
            self.goal = cost.aim(self.goal, tr.cube.estimate, tr.target.estimate, tr.yaw.estimate,
                                 self.cfg.grasp_yaw_weight)
            if tr.cube.stats.jumps > jumps:
                self._reapproach(float(hand[2]))
        self._tracked = self.goal

    def _reapproach(self, hand_z: float) -> None:
        """The cube moved (a confirmed jump) before the grasp: if the hand is already lower than
        MpcConfig.reapproach_height above the grasp, go back in the goal to its last row before the grasp at
        least that high, so that the hand comes down onto the cube's new place from above instead of sweeping
        into it sideways."""
        grip, gates = self.goal.grip, self.goal.gates
        if grip is None or not gates:
            return
        rise = self.cfg.reapproach_height
        grasp_z = float(grip[gates[0], 2])
        if hand_z - grasp_z >= rise:
            return
        high = [r for r in range(min(self.goal_step, gates[0]) + 1) if float(grip[r, 2]) - grasp_z >= rise]
        if high:
            self.held = self.t - high[-1]
            self.waited = {}
            self.reapproaches += 1
            # wait at that row until the hand is back up there (at most retry_return_steps)
            self.rising = (high[-1], grasp_z + 0.8 * rise, self.t + self.cfg.retry_return_steps)

    def _turn(self, q: np.ndarray, wrist: np.ndarray) -> None:
        """MpcConfig.wrist_yaw: the cube's angle in the wrist image, when the whole cube is in view, turns the
        goal's last joint (the cost's `turn`, until the grasp)."""
        from visirl_perception.wrist_cube import image_angle

        angle, _pixels = image_angle(wrist)
        if angle is not None:
            self.goal = self.base_cost.turn(self.goal, self.goal_step, q, angle)

    def track_stats(self) -> dict:
        """The tracker's counts this episode (visirl_planner.tracking.TrackStats per object); {} untracked."""
        return {} if self.tracker is None else {**self.tracker.stats(), "reapproaches": self.reapproaches}

    @property
    def goal_step(self) -> int:
        return self.t - self.held

    def _retry(self, z: np.ndarray, q: np.ndarray) -> Goal | None:
        """The goal to plan with while going back for a retry (None: not going back); see the class."""
        if self.returning is not None:
            home, since = self.returning
            if (self.cost.hold(home, 0, q, self.cfg.retry_home_tolerance, z=z) is None
                    or self.t - since >= self.cfg.retry_return_steps):
                self.returning = None
                self.goal = self.regoal(z)  # seen from (near) the start pose, as at the start of the episode
                self.held, self.waited = self.t, {}  # the new goal starts at its step 0 now
                return None
            return home
        if (self.regoal is not None and self.retries < self.cfg.max_retries and self.q_start is not None
                and self.cost.failed(self.goal, self.goal_step, q)):
            home = self.cost.home_goal(self.goal, self.q_start)
            if home is not None:
                self.retries += 1
                self.returning = (home, self.t)
                return home
        return None

    def goal_now(self, q: np.ndarray | None = None, z: np.ndarray | None = None) -> Goal:
        """The goal from the current goal step; with q (and the keypoints z seen now, for costs whose gates
        look), decide phase stopping first (see the class)."""
        self.holding = None
        if q is not None and z is not None and self.follows_progress:  # how far along, seen in keypoint space
            s = self.base_cost.progress(self.goal, z, q)
            self.held = self.t - s
            return self.base_cost.goal_from_progress(self.goal, s)
        if self.rising is not None and q is not None:
            row, height, until = self.rising
            with torch.no_grad():
                hand, _ = self.base_cost.fk(torch.as_tensor(q, dtype=torch.float32))
            if float(hand[2]) >= height or self.t >= until:
                self.rising = None
            else:
                self.held = self.t - max(row - 1, 0)  # plan step 1 aims at that row, and the plan waits there
                return self.goal.head(row + 1).from_step(self.goal_step)
        if q is not None and self.goal.gates and self.cfg.max_hold > 0:
            gate = self.cost.hold(self.goal, self.goal_step, q, self.cfg.hold_tolerance, z=z)
            if gate is not None and self.waited.get(gate, 0) < self.cfg.max_hold:
                self.waited[gate] = self.waited.get(gate, 0) + 1
                self.held = self.t - (gate - 1)  # goal step gate - 1: plan step 1 aims at the gate row
                self.holding = gate
                return self.goal.head(gate + 1).from_step(self.goal_step)
        return self.goal.from_step(self.goal_step)

    def act(self, z: np.ndarray, q: np.ndarray, q_prev: np.ndarray | None = None, t: int | None = None,
            wrist: np.ndarray | None = None) -> np.ndarray:
        """Replan and return the absolute command (8,). q_prev: the joints one 5 Hz step (0.2 s) ago (default:
        those of the previous call); t: the episode step to plan at (default: one more than the last call);
        wrist: this step's wrist-camera image, for tracking the cube's yaw (MpcConfig.track)."""
        if self.goal is None:
            raise RuntimeError("MpcController: no goal set")
        if t is not None:
            self.t = int(t)
        q = np.asarray(q, dtype=np.float64)
        if q_prev is None:
            q_prev = q if self.q_prev is None else self.q_prev
        if self.q_start is None:
            self.q_start = q.copy()
        warm = None
        if self.cfg.warm_start and self.last is not None:
            warm = torch.cat([self.last.du[:, 1:], self.last.du[:, -1:]], dim=1)
            if self.cfg.warm_start_commands and self.q_prev is not None and self.actions is None:
                # the previous plan's second command (it started from self.q_prev), absolute, as a step from the
                # joints measured now
                target = torch.as_tensor(self.q_prev[:8], dtype=warm.dtype) + self.last.du[0, :2].sum(0)
                warm[:, 0] = target - torch.as_tensor(q[:8], dtype=warm.dtype)
        goal = self._retry(np.asarray(z), q)
        if goal is None:
            if self.tracks:
                self._track(np.asarray(z), q, wrist)
            elif self.cfg.wrist_yaw and wrist is not None and hasattr(self.base_cost, "turn"):
                self._turn(q, wrist)
            goal = self.goal_now(q, np.asarray(z))
        self.last = self.planner.plan(PlanState.single(z, q, q_prev), self.cost, goal, warm)
        self.q_prev = q  # the joints this plan started from
        self.t += 1
        du = self.last.du[0, 0].numpy().astype(np.float64)
        if self.actions is not None:
            return self.actions.command(du, q)
        return np.clip(q[:8] + du, self.lower, self.upper)
