"""expert_node: the scripted expert driving the arm through the topics a teleoperator or policy uses.

Subscribes /joint_states, /visirl/privileged (the demonstrator sees where the cubes are) and
/visirl/episode, synchronised by stamp; at each step publishes /joint_commands (std_msgs/Float64MultiArray,
8 values: 7 arm joint targets in rad + finger position in m) and its phase on /visirl/expert_phase
(std_msgs/String). A new episode (a new episode number in /visirl/episode) restarts the phase machine; once the expert is
done it stops commanding (the simulator holds the last command; a lockstep simulator waits for a reset).
Every field of ExpertConfig is a parameter (noise options for exploration data).
"""

from __future__ import annotations

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from visirl_msgs.msg import EpisodeStatus, PrivilegedState
from visirl_sim.expert import ExpertConfig, ScriptedExpert
from visirl_sim.messages import pose_array
from visirl_description.panda import JOINT_NAMES
from visirl_ros.convert import MessageError, joint_state_to_arrays
from visirl_ros.params import declare_config, freeze_parameters, warn_unknown_overrides
from visirl_compute.log_once import LogOnce
from visirl_ros.node import main_for, synced_subscriptions

RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)


class ExpertNode(Node):
    def __init__(self, **node_kwargs) -> None:
        super().__init__("expert_node", **node_kwargs)
        self.config = declare_config(self, ExpertConfig)
        warn_unknown_overrides(self)
        freeze_parameters(self)
        self.expert = ScriptedExpert(config=self.config)
        self.bad = LogOnce(self.get_logger())
        self.episode = None
        self.pub_cmd = self.create_publisher(Float64MultiArray, "/joint_commands", RELIABLE)
        self.pub_phase = self.create_publisher(String, "/visirl/expert_phase", RELIABLE)
        self.sync = synced_subscriptions(
            self, [(JointState, "/joint_states"), (PrivilegedState, "/visirl/privileged"),
                   (EpisodeStatus, "/visirl/episode")], self.on_step, RELIABLE)
        self.get_logger().info("expert_node: waiting for /joint_states, /visirl/privileged, /visirl/episode")

    def on_step(self, joints: JointState, privileged: PrivilegedState, status: EpisodeStatus) -> None:
        try:
            q = joint_state_to_arrays(joints, JOINT_NAMES).position
            small, big = pose_array(privileged, "small_cube"), pose_array(privileged, "big_cube")
        except (MessageError, ValueError) as exc:
            self.bad("input", f"dropped a step: {exc}")
            return
        if status.episode != self.episode or status.step == 0:
            self.episode = status.episode
            self.expert.reset(q, small, big, episode_seed=status.seed)
        if self.expert.done:
            # Nothing more to do: the simulator holds the last command (and a lockstep one waits for a reset).
            self.pub_phase.publish(String(data=self.expert.phase))
            return
        command = self.expert.act(q)
        self.pub_phase.publish(String(data=self.expert.phase))  # first: in lockstep the command steps the sim
        self.pub_cmd.publish(Float64MultiArray(data=[float(v) for v in command]))


main = main_for(ExpertNode)
