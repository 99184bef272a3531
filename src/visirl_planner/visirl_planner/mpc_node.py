"""mpc_node: visual MPC in the loop: keypoints + joint states in, joint commands out.

Subscribes /keypoints (visirl_msgs/Keypoints), /joint_states (sensor_msgs/JointState) and /visirl/episode
(a new episode re-anchors the goal and resets the plan). Publishes /joint_commands (std_msgs/Float64MultiArray,
8 values, within the joint limits) from a timer at `rate_hz` (5 Hz or faster).
Goal: a goal file (`./visirl goal`): keypoints per 5 Hz step. With goal_mode 'relative' (the paper's relative
demos) it is shifted to start at the first keypoints seen in an episode; 'absolute' uses it as is.
Watchdog: if the newest keypoints or joint states are older than `stale_after` s, the node stops planning,
commands the last measured joint positions (hold) and logs once; it resumes when data flows again.
Malformed input (NaN/inf, wrong length, a K other than the model's) is logged once per kind and dropped.
"""

from __future__ import annotations

import collections
import time

import numpy as np
import torch
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from visirl_msgs.msg import EpisodeStatus, Keypoints
from visirl_planner.config import MpcConfig
from visirl_planner.costs import COSTS, Goal, make_cost
from visirl_planner.goals import load_goal
from visirl_planner.mpc import MpcController
from visirl_sim.robot import COMMAND_LOWER, COMMAND_UPPER, JOINT_NAMES
from visirl_tools.convert import MessageError, joint_state_to_arrays, msg_to_keypoints
from visirl_tools.params import declare, declare_config, freeze_parameters, warn_unknown_overrides
from visirl_tools.rosnode import LogOnce, main_for

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
LEARNING_DT = 0.2  # s, one step of the dynamics model (5 Hz)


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
        threads = int(declare(self, "threads", 1, "torch CPU threads"))
        warn_unknown_overrides(self)
        freeze_parameters(self)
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
        self.goal_keypoints, _ = load_goal(goal_path, expected_k=self.k)
        if cost_path:  # a learned cost (./visirl train irl): its name and arguments come from the checkpoint
            from visirl_planner.irl import load_cost

            cost = load_cost(cost_path)
            if cost.k != self.k:
                raise ValueError(f"mpc_node: {cost_path} is a cost over K={cost.k} keypoints, the dynamics has K={self.k}")
            cost_name = f"{cost.name} from {cost_path}"
        else:
            cost = make_cost(cost_name, num_keypoints=self.k)
        self.controller = MpcController(self.dynamics, cost, self.config)
        self.bad = LogOnce(self.get_logger())
        self.keypoints: tuple[float, np.ndarray] | None = None  # (receive time, (K, 3))
        self.joints: collections.deque[tuple[float, np.ndarray]] = collections.deque(maxlen=200)
        self.episode: int | None = None
        self.anchor_time: float | None = None
        self.holding = False
        self.plans = 0
        self.pub = self.create_publisher(Float64MultiArray, "/joint_commands", RELIABLE)
        self.create_subscription(Keypoints, "/keypoints", self.on_keypoints, RELIABLE)
        self.create_subscription(JointState, "/joint_states", self.on_joints, RELIABLE)
        self.create_subscription(EpisodeStatus, "/visirl/episode", self.on_episode, RELIABLE)
        self.create_timer(1.0 / self.rate_hz, self.on_timer)
        self.get_logger().info(
            f"mpc_node: {self.config.planner} planner, horizon {self.config.horizon}, {self.config.iterations} "
            f"iterations, cost {cost_name}, goal {goal_path} ({len(self.goal_keypoints)} steps, {self.goal_mode}), "
            f"replanning at {self.rate_hz:g} Hz")

    # --- input -------------------------------------------------------------------------------

    def on_keypoints(self, msg: Keypoints) -> None:
        try:
            kp = msg_to_keypoints(msg, expected_k=self.k)
        except MessageError as exc:
            self.bad(exc.kind, f"dropped keypoints: {exc}")
            return
        self.keypoints = (time.monotonic(), kp)

    def on_joints(self, msg: JointState) -> None:
        try:
            q = joint_state_to_arrays(msg, JOINT_NAMES).position
        except MessageError as exc:
            self.bad(exc.kind, f"dropped a joint state: {exc}")
            return
        self.joints.append((time.monotonic(), q))

    def on_episode(self, msg: EpisodeStatus) -> None:
        if msg.episode != self.episode:
            self.episode = msg.episode
            self.anchor_time = None  # re-anchor the goal at the next plan

    # --- control -----------------------------------------------------------------------------

    def _q_at(self, t: float) -> np.ndarray:
        """The joint state received closest to time t (for q_t-1: one 5 Hz step ago)."""
        return min(self.joints, key=lambda item: abs(item[0] - t))[1]

    def on_timer(self) -> None:
        now = time.monotonic()
        fresh_kp = self.keypoints is not None and now - self.keypoints[0] <= self.stale_after
        fresh_q = bool(self.joints) and now - self.joints[-1][0] <= self.stale_after
        if not (fresh_kp and fresh_q):
            if not self.holding:
                what = " and ".join(n for n, ok in (("keypoints", fresh_kp), ("joint states", fresh_q)) if not ok)
                self.get_logger().warning(f"watchdog: no fresh {what} for {self.stale_after:g} s: holding position")
                self.holding = True
            if self.joints:
                q = self.joints[-1][1]
                self.publish(np.concatenate([q[:7], [q[7]]]))
            return
        if self.holding:
            self.get_logger().info("watchdog: input flows again: planning resumes")
            self.holding = False
            self.anchor_time = None
        kp, q = self.keypoints[1], self.joints[-1][1]
        if self.anchor_time is None:
            goal = self.goal_keypoints.copy()
            if self.goal_mode == "relative":
                goal[:, :, :2] += kp[None, :, :2] - goal[:1, :, :2]
            self.controller.reset(Goal(torch.from_numpy(goal)))
            self.anchor_time = now
        step = int((now - self.anchor_time) / LEARNING_DT)
        cmd = self.controller.act(kp, q, q_prev=self._q_at(now - LEARNING_DT), t=step)
        self.plans += 1
        self.publish(cmd)

    def publish(self, cmd: np.ndarray) -> None:
        cmd = np.clip(np.asarray(cmd, dtype=np.float64), COMMAND_LOWER, COMMAND_UPPER)
        if not np.all(np.isfinite(cmd)):
            self.bad("command", "planner produced a non-finite command: not sent", level="error")
            return
        self.pub.publish(Float64MultiArray(data=cmd.tolist()))


main = main_for(MpcNode)
