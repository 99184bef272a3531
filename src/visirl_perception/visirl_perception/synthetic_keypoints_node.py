"""synthetic_keypoints: publishes moving keypoints on /keypoints at a fixed rate.

A stand-in for keypoint_node while developing or testing what consumes keypoints (topic tools, bags,
the MPC node): K keypoints circle the image centre, each with its own radius and phase.

Parameters: rate_hz (float, 30.0), num_keypoints (int, 8), width / height (int, 64 px),
frame_id (str, "camera").
"""

from __future__ import annotations

import math

import numpy as np
from rclpy.node import Node
from rcl_interfaces.msg import ParameterDescriptor

from visirl_msgs.msg import Keypoints
from visirl_ros.convert import keypoints_to_msg
from visirl_ros.node import main_for


class SyntheticKeypointsNode(Node):
    def __init__(self, **node_kwargs) -> None:
        super().__init__("synthetic_keypoints", **node_kwargs)
        d = ParameterDescriptor
        self.rate_hz = float(self.declare_parameter("rate_hz", 30.0, d(description="publish rate (Hz)")).value)
        self.k = int(self.declare_parameter("num_keypoints", 8, d(description="K, keypoints per message")).value)
        self.width = int(self.declare_parameter("width", 64, d(description="image width (px)")).value)
        self.height = int(self.declare_parameter("height", 64, d(description="image height (px)")).value)
        self.frame_id = str(self.declare_parameter("frame_id", "camera", d(description="header frame")).value)
        if self.rate_hz <= 0 or self.k <= 0 or self.width <= 0 or self.height <= 0:
            raise ValueError("rate_hz, num_keypoints, width and height must be positive")
        self.pub = self.create_publisher(Keypoints, "/keypoints", 10)
        self.step = 0
        self.timer = self.create_timer(1.0 / self.rate_hz, self.publish_once)
        self.get_logger().info(f"publishing {self.k} keypoints on /keypoints at {self.rate_hz:g} Hz")

    def keypoints_at(self, step: int) -> np.ndarray:
        """(K, 3) keypoints at a step: circles around the centre, intensity in (0, 1]."""
        t = step / self.rate_hz
        k = np.arange(self.k)
        radius = (0.15 + 0.25 * (k + 1) / self.k) * min(self.width, self.height)
        phase = 2 * math.pi * k / self.k + t * (0.5 + 0.1 * k)
        x = self.width / 2 + radius * np.cos(phase)
        y = self.height / 2 + radius * np.sin(phase)
        intensity = 0.5 + 0.5 * np.cos(phase) ** 2
        return np.stack([x, y, intensity], axis=1)

    def publish_once(self) -> None:
        msg = keypoints_to_msg(self.keypoints_at(self.step), self.width, self.height)
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = self.frame_id
        self.pub.publish(msg)
        self.step += 1


main = main_for(SyntheticKeypointsNode)
