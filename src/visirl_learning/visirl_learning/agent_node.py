"""agent_node: the AIRL / TD-MPC agent in the loop: keypoints + joint states in, joint commands out.

Subscribes /keypoints (visirl_msgs/Keypoints), /joint_states (sensor_msgs/JointState) and /visirl/episode, all
three of one simulator step paired by stamp (a lockstep simulator, as `./visirl eval --ros` runs it). It decides
every `control_per_step` steps (5 Hz at 30 Hz) from that step's keypoints and joints (the agent's features, MPPI
in its latent space, the robot's IK: visirl_learning.agent_env.AirlPolicy) and ramps the commands in between,
exactly as the in-process evaluation does. Publishes /joint_commands (std_msgs/Float64MultiArray, 8 values,
clamped to the joint limits). A new episode (or step 0) resets the planner's warm start.
Malformed input (NaN/inf, wrong length, a K other than the agent's) is logged once per kind and dropped.
"""

from __future__ import annotations

import numpy as np
import torch
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from visirl_msgs.msg import EpisodeStatus, Keypoints
from visirl_planner.step_pairing import StepPairing, send_command
from visirl_ros.params import declare, freeze_parameters, warn_unknown_overrides
from visirl_compute.log_once import LogOnce
from visirl_ros.node import main_for, synced_subscriptions

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


class AgentNode(Node):
    def __init__(self, **node_kwargs) -> None:
        super().__init__("agent_node", **node_kwargs)
        checkpoint = str(declare(self, "checkpoint", "", "agent checkpoint (./visirl train airl: airl.safetensors)"))
        self.control_per_step = int(declare(self, "control_per_step", 6,
                                            "simulator steps per decision (30 Hz / 5 Hz)"))
        threads = int(declare(self, "threads", 1, "torch CPU threads"))
        warn_unknown_overrides(self)
        freeze_parameters(self)
        if not checkpoint:
            raise ValueError("agent_node: set the 'checkpoint' parameter (-p checkpoint:=PATH)")
        if self.control_per_step < 1 or threads < 1:
            raise ValueError("agent_node: control_per_step and threads must be >= 1")
        torch.set_num_threads(threads)
        from visirl_description.actions import ActionSpace
        from visirl_learning.agent_env import observer_from_meta
        from visirl_learning.airl import load_airl

        self.agent, _disc, action_cfg, meta = load_airl(checkpoint)
        extra = meta.get("extra", {})
        self.k = int(extra.get("num_keypoints", 0))
        if not self.k:
            raise ValueError(f"agent_node: {checkpoint} does not say its keypoint count (not from ./visirl train airl?)")
        self.image_size, self.views = int(extra["image_size"]), int(extra.get("views", 1))
        self.actions = ActionSpace(action_cfg)
        self.observer = observer_from_meta(extra, self.actions, self.k, self.image_size, self.views)
        if self.observer.dim != meta["config"]["obs_dim"]:
            raise ValueError(f"agent_node: {checkpoint}: {meta['config']['obs_dim']} observation features, its "
                             f"observer gives {self.observer.dim}")
        self.plans = 0
        self.bad = LogOnce(self.get_logger())
        self.pairing = StepPairing(self.control_per_step, self.k, self.bad, self.start_episode, self.decide)
        self.pub = self.create_publisher(Float64MultiArray, "/joint_commands", RELIABLE)
        self.sync = synced_subscriptions(
            self, [(Keypoints, "/keypoints"), (JointState, "/joint_states"), (EpisodeStatus, "/visirl/episode")],
            self.on_step, RELIABLE)
        self.get_logger().info(
            f"agent_node: {checkpoint} (K={self.k}, {self.image_size} px x {self.views} views, reward "
            f"{meta['config']['airl']['reward']}, {meta['step']} decisions of training), MPPI "
            f"{self.agent.cfg.num_samples} samples x {self.agent.cfg.iterations} iterations, deciding every "
            f"{self.control_per_step} simulator steps")

    def on_step(self, kp_msg: Keypoints, js_msg: JointState, status: EpisodeStatus) -> None:
        """One simulator step's inputs (same stamp) in, that step's command out."""
        cmd = self.pairing(kp_msg, js_msg, status)
        if cmd is not None:
            send_command(self.pub, cmd, self.bad, "the agent")

    def start_episode(self, kp: np.ndarray, q: np.ndarray) -> None:
        self.agent.reset()
        self.observer.start(kp)

    def decide(self, kp: np.ndarray, q: np.ndarray, q_prev: np.ndarray, decision: int, _wrist=None) -> np.ndarray:
        features = self.observer.features(kp, q, q_prev, decision)
        cmd = self.actions.command(self.agent.plan(features, explore=False), q)
        self.plans += 1
        return cmd


main = main_for(AgentNode)
