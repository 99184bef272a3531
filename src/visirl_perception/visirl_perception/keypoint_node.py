"""keypoint_node: camera images -> keypoints.

Subscribes /camera/image_raw (sensor_msgs/Image, sensor-data QoS; rgb8, bgr8, rgba8, bgra8 and mono8 are
converted). Publishes /keypoints (visirl_msgs/Keypoints, the image's header unchanged) and an overlay
/keypoints/image (rgb8, keypoints drawn on the frame), rendered only while someone subscribes to it.
Parameters: checkpoint (a keypoint checkpoint from `./visirl train keypoints`), device, threads.
A malformed image (unknown encoding, wrong size, truncated data) is logged once per kind and dropped.
"""

from __future__ import annotations

import numpy as np
import torch
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Image

from visirl_msgs.msg import Keypoints
from visirl_perception.keypoint_net import images_to_tensor
from visirl_perception.train import load_detector
from visirl_ros.convert import MessageError, image_msg_to_rgb, keypoints_to_msg, rgb_to_image_msg
from visirl_ros.params import declare, freeze_parameters, warn_unknown_overrides
from visirl_compute.log_once import LogOnce
from visirl_ros.node import main_for


def draw_keypoints(rgb: np.ndarray, kp: np.ndarray, scale: int = 4) -> np.ndarray:
    """The frame upscaled by `scale` with each keypoint drawn as a circle (radius ~ intensity)."""
    import cv2

    img = cv2.resize(rgb, (rgb.shape[1] * scale, rgb.shape[0] * scale), interpolation=cv2.INTER_NEAREST)
    colors = [(255, 255, 0), (0, 255, 255), (255, 0, 255), (0, 255, 0), (255, 128, 0), (0, 128, 255),
              (255, 255, 255), (128, 255, 128)]
    for k, (x, y, i) in enumerate(kp):
        cv2.circle(img, (int(round(x * scale)), int(round(y * scale))), int(2 + 4 * i), colors[k % len(colors)], 1,
                   lineType=cv2.LINE_AA)
    return img


class KeypointNode(Node):
    def __init__(self, **node_kwargs) -> None:
        super().__init__("keypoint_node", **node_kwargs)
        checkpoint = str(declare(self, "checkpoint", "", "keypoint checkpoint (.safetensors) to load"))
        device = str(declare(self, "device", "cpu", "torch device for inference"))
        threads = int(declare(self, "threads", 1, "torch CPU threads for inference"))
        warn_unknown_overrides(self)
        freeze_parameters(self)
        if not checkpoint:
            raise ValueError("keypoint_node: set the 'checkpoint' parameter (-p checkpoint:=PATH)")
        if threads < 1:
            raise ValueError("keypoint_node: threads must be >= 1")
        torch.set_num_threads(threads)
        self.detector = load_detector(checkpoint).to(device)
        self.device = device
        self.size = self.detector.cfg.image_size
        self.width = self.detector.cfg.image_width  # views side by side
        self.bad = LogOnce(self.get_logger())
        self.pub = self.create_publisher(Keypoints, "/keypoints", QoSProfile(depth=10,
                                                                             reliability=ReliabilityPolicy.RELIABLE))
        self.pub_overlay = self.create_publisher(Image, "/keypoints/image", 10)
        self.create_subscription(Image, "/camera/image_raw", self.on_image, qos_profile_sensor_data)
        self.get_logger().info(f"keypoint_node: {self.detector.cfg.num_keypoints} keypoints from {checkpoint} "
                               f"({self.width}x{self.size} images, {self.detector.cfg.views} view(s))")

    @torch.no_grad()
    def detect(self, rgb: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 -> (K, 3) keypoints (x px, y px, intensity)."""
        return self.detector(images_to_tensor(rgb).to(self.device))[0].cpu().numpy()

    def on_image(self, msg: Image) -> None:
        try:
            rgb = image_msg_to_rgb(msg, expected_hw=(self.size, self.width))
        except MessageError as exc:
            self.bad(exc.kind, f"dropped an image: {exc}")
            return
        kp = self.detect(rgb)
        out = keypoints_to_msg(kp, msg.width, msg.height)
        out.header = msg.header
        self.pub.publish(out)
        if self.pub_overlay.get_subscription_count() > 0:
            overlay = rgb_to_image_msg(draw_keypoints(rgb, kp))
            overlay.header = msg.header
            self.pub_overlay.publish(overlay)


main = main_for(KeypointNode)
