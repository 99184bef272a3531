"""mpc_node: visual MPC in the loop: keypoints + joint states in, joint commands out.

Subscribes /keypoints (visirl_msgs/Keypoints), /joint_states (sensor_msgs/JointState) and /visirl/episode
(a new episode re-anchors the goal and resets the plan). Publishes /joint_commands (std_msgs/Float64MultiArray,
8 values, within the joint limits).
Goal: a goal file (`./visirl goal`): keypoints (and joints, commands) per 5 Hz step of one demonstration or of a
set of them. With goal_mode 'relative' the cost makes each episode's goal from the first keypoints seen in it
(`Cost.episode_goal`: for the paper's costs the demonstration nearest in keypoints, shifted to start there; for
task_frame the grasp-frame path of the demo nearest the located cube, which needs the goal file's joints);
'absolute' uses the first demonstration as is.
step_mode 'timer' (default, a live robot): decides at `rate_hz` (5 Hz or faster) on the arrival of fresh keypoints
(a decision is due 1/rate_hz after the last one; so the image -> command latency is the detector's and the
planner's time, not a timer's phase) and publishes the plan's first action, then a visirl_msgs/PlanStatus on
/mpc/plan (the image stamp it used, the planner's time). Time is the node's clock: with use_sim_time it is the
simulator's /clock. Watchdog (a timer, 4x per stale_after): if the newest keypoints or joint states are older than
`stale_after` s, the node stops planning, commands the last measured joint positions (hold) and logs once; it
resumes where the episode was when data flows again (a restarted keypoint_node). A new episode (/visirl/episode) re-anchors the goal at the first keypoints of an
image stamped at or after the episode's first step, never at a frame of the last episode still in flight.
step_mode 'sim_steps' (a lockstep simulator, `./visirl eval --ros`): acts once per simulator step, when the
keypoints, joint states and episode status of that step (same stamp) are in; it decides every
`control_per_step` steps (5 Hz at 30 Hz) and ramps the commands in between, exactly as the in-process
evaluation does. A lockstep simulator waits for the command, so nothing goes stale there.
With a config that reads a wrist camera (MpcConfig.uses_wrist: track with grasp_yaw_weight or wrist_position)
it also subscribes /wrist_camera/image_raw (sensor_msgs/Image rgb8) and passes the newest image to the tracker
(sim_steps: the one of the same step; the wrist camera's calibration from the wrist_fov_deg and wrist_offset
parameters, as sim_node's).
Malformed input (NaN/inf, wrong length, a K other than the model's) is logged once per kind and dropped.
"""

from __future__ import annotations

import collections
import time

import numpy as np
import torch
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Float64MultiArray

from visirl_msgs.msg import EpisodeStatus, Keypoints, PlanStatus
from visirl_planner.config import MpcConfig
from visirl_planner.registry import COSTS, make_cost
from visirl_planner.costs import Goal
from visirl_planner.goals import load_goal_demos
from visirl_planner.mpc import MpcController
from visirl_description.actions import CommandRamp
from visirl_planner.step_pairing import StepPairing, send_command
from visirl_description.panda import JOINT_NAMES
from visirl_ros.convert import MessageError, image_msg_to_rgb, joint_state_to_arrays, msg_to_observed, stamp_to_ns
from visirl_ros.params import declare, declare_config, tunable_parameters, warn_unknown_overrides
from visirl_compute.log_once import LogOnce
from visirl_ros.node import main_for, synced_subscriptions

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
LEARNING_DT = 0.2  # s, one step of the dynamics model (5 Hz)
STEP_MODES = ("timer", "sim_steps")
#: MpcConfig fields `./visirl param set /mpc_node NAME VALUE` changes while the node runs (the planner reads them
#: at every decision); the others shape the planner and are read at start-up.
TUNABLE = ("iterations", "lr", "lr_decay", "optimizer", "population", "elites", "init_std", "hold_tolerance",
           "max_hold", "max_retries", "grasp_yaw_weight", "reapproach_height")


class MpcNode(Node):
    def __init__(self, **node_kwargs) -> None:
        super().__init__("mpc_node", **node_kwargs)
        self.config = declare_config(self, MpcConfig)
        dynamics_path = str(declare(self, "dynamics", "", "dynamics checkpoint (./visirl train dynamics)"))
        cost_name = str(declare(self, "cost", "keypoint_goal", f"cost name ({', '.join(sorted(COSTS))})"))
        cost_path = str(declare(self, "cost_checkpoint", "", "learned cost checkpoint ('' = hand-written cost)"))
        goal_path = str(declare(self, "goal", "", "goal file (.npz from ./visirl goal)"))
        self.goal_mode = str(declare(self, "goal_mode", "relative", "'relative' (shift to the start) or 'absolute'"))
        self.rate_hz = float(declare(self, "rate_hz", 5.0, "replanning rate (Hz), >= 5"))
        self.stale_after = float(declare(self, "stale_after", 0.5, "watchdog: input older than this (s) -> hold"))
        self.step_mode = str(declare(self, "step_mode", "timer", "'timer' (replan at rate_hz, wall clock) or "
                                     "'sim_steps' (act on every simulator step, ramp between 5 Hz decisions)"))
        self.control_per_step = int(declare(self, "control_per_step", 6,
                                            "camera frames (simulator steps) per decision, 30 Hz / 5 Hz: the "
                                            "commands in between ramp to the decision"))
        threads = int(declare(self, "threads", 1, "torch CPU threads"))
        wrist_fov = float(declare(self, "wrist_fov_deg", 70.0, "wrist camera field of view (deg; SimConfig's)"))
        wrist_offset = [float(v) for v in declare(self, "wrist_offset", [0.06, 0.0, 0.0],
                                                  "wrist camera position in the hand frame (m; SimConfig's)")]
        warn_unknown_overrides(self)
        tunable_parameters(self, TUNABLE, self.retune)
        if self.step_mode not in STEP_MODES:
            raise ValueError(f"mpc_node: step_mode must be one of {', '.join(STEP_MODES)}, got {self.step_mode!r}")
        if self.control_per_step < 1:
            raise ValueError("mpc_node: control_per_step must be >= 1")
        if not dynamics_path:
            raise ValueError("mpc_node: set the 'dynamics' parameter (-p dynamics:=PATH)")
        if not goal_path:
            raise ValueError("mpc_node: set the 'goal' parameter (-p goal:=FILE from ./visirl goal)")
        if self.goal_mode not in ("relative", "absolute"):
            raise ValueError(f"mpc_node: goal_mode must be 'relative' or 'absolute', got {self.goal_mode!r}")
        if self.rate_hz < 5.0 or self.stale_after <= 0 or threads < 1:
            raise ValueError("mpc_node: rate_hz must be >= 5, stale_after > 0, threads >= 1")
        torch.set_num_threads(threads)
        from visirl_dynamics.train import load_dynamics

        self.dynamics = load_dynamics(dynamics_path)
        self.k = self.dynamics.cfg.num_keypoints
        self.points = getattr(self.dynamics.cfg, "state", "image") == "points"  # decides from /keypoints' points
        self.goal_keypoints, _, goal_q, goal_u = load_goal_demos(goal_path, expected_k=self.k)
        self.goal_joints = None if goal_q is None else torch.from_numpy(goal_q)
        self.goal_commands = None if goal_u is None else torch.from_numpy(goal_u)
        if cost_path:  # a learned cost (./visirl train irl): its name and arguments come from the checkpoint
            from visirl_planner.registry import load_cost

            cost = load_cost(cost_path)
            if cost.k != self.k:
                raise ValueError(f"mpc_node: {cost_path} is a cost over K={cost.k} keypoints, the dynamics has K={self.k}")
            cost_name = f"{cost.name} from {cost_path}"
        else:
            cost = make_cost(cost_name, num_keypoints=self.k)
        if getattr(cost, "needs_demo_joints", False) and (self.goal_joints is None or self.goal_mode != "relative"):
            raise ValueError(f"mpc_node: the {cost.name} cost needs goal_mode 'relative' and a goal file with the "
                             f"demonstrations' joints ({goal_path} has {'none' if self.goal_joints is None else 'them'}; "
                             "./visirl goal writes them)")
        self.cost = cost
        self.controller = MpcController(self.dynamics, cost, self.config)
        from visirl_description.cameras import WristCamera

        self.controller.wrist_camera = WristCamera(wrist_fov, tuple(wrist_offset))
        self.wrist: np.ndarray | None = None  # the newest wrist image (timer mode)
        self.bad = LogOnce(self.get_logger())
        self.keypoints: tuple[float, np.ndarray, object] | None = None  # (receive time, (K, 3), header)
        self.joints: collections.deque[tuple[float, np.ndarray]] = collections.deque(maxlen=200)
        self.episode: int | None = None
        self.episode_start_ns = 0  # stamp of the first /visirl/episode seen of the current episode
        self.episode_seen_at = -1e9
        self.started = time.monotonic()
        self.anchor_time: float | None = None
        self.last_plan: float | None = None
        self.decision = 0
        self.holding = False
        self.plans = 0
        self.pub = self.create_publisher(Float64MultiArray, "/joint_commands", RELIABLE)
        self.pub_plan = self.create_publisher(PlanStatus, "/mpc/plan", RELIABLE)
        self.uses_wrist = self.config.uses_wrist
        if self.step_mode == "timer":
            self.ramp = CommandRamp(self.control_per_step)  # a decision is streamed over the frames after it
            self.create_subscription(Keypoints, "/keypoints", self.on_keypoints, RELIABLE)
            self.create_subscription(JointState, "/joint_states", self.on_joints, RELIABLE)
            self.create_subscription(EpisodeStatus, "/visirl/episode", self.on_episode, RELIABLE)
            if self.uses_wrist:
                self.create_subscription(Image, "/wrist_camera/image_raw", self.on_wrist, RELIABLE)
            # The watchdog checks 4x per stale_after (at least at rate_hz): a hold within ~1.25 stale_after.
            self.create_timer(min(1.0 / self.rate_hz, self.stale_after / 4), self.on_timer)
            self.ramp_index: int | None = None  # frames since the last decision (None: no decision to ramp to)
            clock = "sim time (/clock)" if self.get_parameter("use_sim_time").value else "wall time"
            pace = f"deciding at {self.rate_hz:g} Hz on fresh keypoints, {clock}"
        else:
            self.pairing = StepPairing(self.control_per_step, self.k, self.bad, self.start_episode, self.decide_step,
                                       points=self.points)
            topics = [(Keypoints, "/keypoints"), (JointState, "/joint_states"), (EpisodeStatus, "/visirl/episode")]
            self.sync = synced_subscriptions(
                self, topics + ([(Image, "/wrist_camera/image_raw")] if self.uses_wrist else []), self.on_step,
                RELIABLE)
            pace = f"acting on every simulator step, deciding every {self.control_per_step}"
        if self.uses_wrist:
            pace += ", reading the wrist camera"
        d, t = self.goal_keypoints.shape[:2]
        self.get_logger().info(
            f"mpc_node: {self.config.planner} planner, horizon {self.config.horizon}, {self.config.iterations} "
            f"iterations, cost {cost_name}, goal {goal_path} ({d} x {t} steps, {self.goal_mode}), {pace}")

    def retune(self, changes: dict) -> None:
        """Run-time MpcConfig changes (TUNABLE): validated as a whole config, then used from the next decision."""
        import dataclasses

        cfg = dataclasses.replace(self.config, **changes)  # ValueError (the reason) if the result is invalid
        self.config = self.controller.cfg = self.controller.planner.cfg = cfg

    def make_goal(self, kp: np.ndarray) -> Goal:
        """The goal of an episode that starts with keypoints `kp` (see the module docstring)."""
        if self.goal_mode == "relative":
            return self.cost.episode_goal(torch.from_numpy(self.goal_keypoints), self.goal_joints,
                                          torch.from_numpy(kp), self.goal_commands)
        return Goal.from_demo(torch.from_numpy(self.goal_keypoints[0]))

    # --- input -------------------------------------------------------------------------------

    def now(self) -> float:
        """The node's time in seconds: ROS time (the simulator's /clock with use_sim_time, else wall time)."""
        return self.get_clock().now().nanoseconds * 1e-9

    def on_keypoints(self, msg: Keypoints) -> None:
        try:
            kp = msg_to_observed(msg, expected_k=self.k, points=self.points)
        except MessageError as exc:
            self.bad(exc.kind, f"dropped keypoints: {exc}")
            return
        if stamp_to_ns(msg.header.stamp) < self.episode_start_ns:
            return  # a frame of the last episode, still in flight after the reset
        self.keypoints = (self.now(), kp, msg.header)
        if self.last_plan is None or self.now() - self.last_plan >= 1.0 / self.rate_hz - 1e-3:
            self.decide()
        elif not self.holding and self.ramp_index is not None:  # between decisions: the next ramp command
            self.ramp_index = min(self.ramp_index + 1, self.control_per_step - 1)
            self.publish(self.ramp.command(self.ramp_index), header=msg.header, mode="ramp")

    def on_joints(self, msg: JointState) -> None:
        try:
            q = joint_state_to_arrays(msg, JOINT_NAMES).position
        except MessageError as exc:
            self.bad(exc.kind, f"dropped a joint state: {exc}")
            return
        self.joints.append((self.now(), q))

    def on_wrist(self, msg: Image) -> None:
        try:
            self.wrist = image_msg_to_rgb(msg)
        except MessageError as exc:
            self.bad(exc.kind, f"dropped a wrist image: {exc}")

    def on_episode(self, msg: EpisodeStatus) -> None:
        if msg.episode != self.episode:
            self.episode = msg.episode
            # Frames stamped before the first status seen of this episode belong to an earlier one (the first
            # seen is step 0 unless this node joined mid-episode; then a few frames more are skipped).
            self.episode_start_ns = stamp_to_ns(msg.header.stamp)
            self.episode_seen_at = self.now()
            self.anchor_time = None  # re-anchor the goal at the next plan
            self.last_plan = None
            if self.step_mode == "timer":
                self.ramp_index = None
            if self.keypoints is not None and stamp_to_ns(self.keypoints[2].stamp) < self.episode_start_ns:
                self.keypoints = None

    # --- control -----------------------------------------------------------------------------

    def _q_at(self, t: float) -> np.ndarray:
        """The joint state received closest to time t (for q_t-1: one 5 Hz step ago)."""
        return min(self.joints, key=lambda item: abs(item[0] - t))[1]

    def fresh(self) -> tuple[bool, bool]:
        """(keypoints fresh, joint states fresh) by the watchdog's stale_after."""
        now = self.now()
        return (self.keypoints is not None and now - self.keypoints[0] <= self.stale_after,
                bool(self.joints) and now - self.joints[-1][0] <= self.stale_after)

    def on_timer(self) -> None:
        """The watchdog: hold the arm while the inputs are stale (the decisions come with the keypoints)."""
        fresh_kp, fresh_q = self.fresh()
        if fresh_kp and fresh_q:
            return
        if self.plans == 0:  # no decision yet: hold quietly, say once what is missing after 5 s
            if not self.holding and time.monotonic() - self.started > 5.0:
                self.get_logger().warning(f"no {_missing(fresh_kp, fresh_q)} after 5 s: holding (is keypoint_node running, and are the "
                                          "images the size its detector expects?)")
                self.holding = True
        elif self.keypoints is None and self.now() - self.episode_seen_at < 1.0:
            pass  # a new episode's first image on its way: hold quietly
        elif not self.holding:
            self.get_logger().warning(f"watchdog: no fresh {_missing(fresh_kp, fresh_q)} for {self.stale_after:g} s: holding position")
            self.holding = True
        self.ramp_index = None
        if self.joints:
            q = self.joints[-1][1]
            self.publish(np.concatenate([q[:7], [q[7]]]), mode="hold")

    def decide(self) -> None:
        """One decision from the newest keypoints and joint states (timer mode)."""
        fresh_kp, fresh_q = self.fresh()
        if not (fresh_kp and fresh_q):
            return
        now = self.now()
        if self.holding:  # the episode goes on where it was (the controller keeps its phase and its estimates)
            self.get_logger().info("watchdog: input flows again: planning resumes")
            self.holding = False
        _, kp, header = self.keypoints
        q = self.joints[-1][1]
        if self.anchor_time is None:
            self.controller.reset(self.make_goal(kp), regoal=self.make_goal)
            self.ramp.reset(q[:8])
            self.anchor_time = now
        step = int(round((now - self.anchor_time) / LEARNING_DT))
        t0 = time.perf_counter()
        cmd = self.controller.act(kp, q, q_prev=self._q_at(now - LEARNING_DT), t=step, wrist=self.wrist)
        self.last_plan = now
        self.decision = step
        self.plans += 1
        # Streamed as in process: the decision is reached over control_per_step frames (CommandRamp).
        self.ramp.decide(cmd)
        self.ramp_index = 0
        self.publish(self.ramp.command(0), header=header, plan_ms=1e3 * (time.perf_counter() - t0))

    def on_step(self, kp_msg: Keypoints, js_msg: JointState, status: EpisodeStatus, wrist_msg: Image | None = None
                ) -> None:
        """sim_steps mode: one simulator step's inputs (same stamp) in, that step's command out."""
        cmd = self.pairing(kp_msg, js_msg, status, wrist_msg)
        if cmd is not None:
            self.publish(cmd)

    def start_episode(self, kp: np.ndarray, q: np.ndarray) -> None:
        """sim_steps mode: a new episode re-anchors the goal at its first keypoints."""
        self.controller.reset(self.make_goal(kp), regoal=self.make_goal)

    def decide_step(self, kp: np.ndarray, q: np.ndarray, q_prev: np.ndarray, decision: int, wrist) -> np.ndarray:
        """sim_steps mode: one decision, from this step's inputs and the joints of the last decision."""
        cmd = self.controller.act(kp, q, q_prev=q_prev, t=decision, wrist=wrist)
        self.plans += 1
        return cmd

    def publish(self, cmd: np.ndarray, mode: str = "plan", header=None, plan_ms: float = 0.0) -> None:
        cmd = send_command(self.pub, cmd, self.bad, "planner")
        if cmd is not None and self.step_mode == "timer":
            status = PlanStatus(mode=mode, episode=int(self.episode or 0), decision=int(self.decision),
                                plan_ms=float(plan_ms), command=cmd.tolist())
            if header is not None:
                status.header = header
            else:
                status.header.stamp = self.get_clock().now().to_msg()
            self.pub_plan.publish(status)


def _missing(fresh_kp: bool, fresh_q: bool) -> str:
    """'keypoints', 'joint states' or both: what the watchdog found stale."""
    return " and ".join(n for n, ok in (("keypoints", fresh_kp), ("joint states", fresh_q)) if not ok)


main = main_for(MpcNode)
