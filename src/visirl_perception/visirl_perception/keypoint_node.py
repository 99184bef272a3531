"""keypoint_node: camera images -> keypoints.

Subscribes /camera/image_raw (sensor_msgs/Image, sensor-data QoS; rgb8, bgr8, rgba8, bgra8 and mono8 are
converted). Publishes /keypoints (visirl_msgs/Keypoints, the image's header unchanged) and an overlay
/keypoints/image (rgb8, keypoints drawn on the frame), rendered only while someone subscribes to it.
Parameters: checkpoint (a keypoint checkpoint from `./visirl train keypoints`), device, threads.
A malformed image (unknown encoding, wrong size, truncated data) is logged once per kind and dropped.

3D keypoints (use_depth): with an RGB-D camera the node also subscribes /camera/depth/image_raw (registered to the
colour image: same camera, size and stamp; 32FC1 m or 16UC1 mm), /camera/camera_info (K) and /tf_static (the
camera's optical frame in base_frame), pairs each image with the depth image of the same stamp, and publishes
the keypoints with their base-frame points (visirl_perception.keypoints_3d). That calibration is all it knows of
the camera; until it has arrived the keypoints go out without points (logged once).
"""

from __future__ import annotations

import numpy as np
import torch
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image
from tf2_msgs.msg import TFMessage

from visirl_description.cameras import PinholeCamera
from visirl_description.panda import BASE_FRAME
from visirl_msgs.msg import Keypoints
from visirl_perception.keypoints_3d import lift_keypoints
from visirl_perception.keypoint_net import images_to_tensor
from visirl_perception.train import load_detector
from visirl_ros.convert import (MessageError, depth_msg_to_array, image_msg_to_rgb, keypoints_to_msg,
                                rgb_to_image_msg, stamp_to_ns)
from visirl_ros.sync import ExactTimeSync
from visirl_ros.transforms import StaticTransforms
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
        self.use_depth = bool(declare(self, "use_depth", False,
                                      "3D keypoints from /camera/depth/image_raw, /camera/camera_info and /tf_static"))
        self.base_frame = str(declare(self, "base_frame", BASE_FRAME, "frame of the 3D keypoints"))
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
        if self.use_depth:
            if self.detector.cfg.views != 1:
                raise ValueError("keypoint_node: use_depth needs a one-view detector")
            latched = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
            self.transforms = StaticTransforms()
            self.info: CameraInfo | None = None
            self.sync = ExactTimeSync(2, self.on_image)  # called with (image, depth) of one stamp
            self._camera: PinholeCamera | None = None  # derived from info and transforms; None: not yet
            for slot, topic in enumerate(("/camera/image_raw", "/camera/depth/image_raw")):
                self.create_subscription(Image, topic, lambda m, k=slot: self.sync.add(k, stamp_to_ns(m.header.stamp), m),
                                         qos_profile_sensor_data)
            self.create_subscription(CameraInfo, "/camera/camera_info", self.on_camera_info, latched)
            self.create_subscription(TFMessage, "/tf_static", self.on_tf_static, latched)
        else:
            self.create_subscription(Image, "/camera/image_raw", self.on_image, qos_profile_sensor_data)
        self.get_logger().info(f"keypoint_node: {self.detector.cfg.num_keypoints} keypoints from {checkpoint} "
                               f"({self.width}x{self.size} images, {self.detector.cfg.views} view(s))")

    @torch.no_grad()
    def detect(self, rgb: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 -> (K, 3) keypoints (x px, y px, intensity)."""
        return self.detector(images_to_tensor(rgb).to(self.device))[0].cpu().numpy()

    def on_image(self, msg: Image, depth: Image | None = None) -> None:
        try:
            rgb = image_msg_to_rgb(msg, expected_hw=(self.size, self.width))
            depth_m = None if depth is None else depth_msg_to_array(depth, expected_hw=(self.size, self.width))
        except MessageError as exc:
            self.bad(exc.kind, f"dropped an image: {exc}")
            return
        kp = self.detect(rgb)
        points = None
        if depth_m is not None:
            camera = self.camera(msg.header.frame_id)
            if camera is None:
                self.bad("calibration", f"no calibration of camera frame '{msg.header.frame_id}' in "
                                        f"'{self.base_frame}' yet (/camera/camera_info, /tf_static): keypoints "
                                        "without 3D points until it arrives")
            elif not (depth_m > 0).any():
                self.bad("depth", "a depth image without any reading: keypoints without 3D points")
            else:
                points = lift_keypoints(kp, depth_m, camera)
        out = keypoints_to_msg(kp, msg.width, msg.height, points=points,
                               points_frame_id=self.base_frame if points is not None else "")
        out.header = msg.header
        self.pub.publish(out)
        if self.pub_overlay.get_subscription_count() > 0:
            overlay = rgb_to_image_msg(draw_keypoints(rgb, kp))
            overlay.header = msg.header
            self.pub_overlay.publish(overlay)
    def on_camera_info(self, msg: CameraInfo) -> None:
        self.info, self._camera = msg, None

    def on_tf_static(self, msg: TFMessage) -> None:
        try:
            self.transforms.add(msg.transforms)
        except MessageError as exc:
            self.bad(exc.kind, f"dropped a /tf_static message: {exc}")
            return
        self._camera = None

    def camera(self, frame_id: str) -> PinholeCamera | None:
        """The calibration of the camera whose image has `frame_id`: K from CameraInfo (of that frame), its pose
        in base_frame from /tf_static; None while either is missing or unusable. Derived once per calibration
        message, not per frame."""
        if self.info is None or self.info.header.frame_id != frame_id:
            return None
        if self._camera is None:
            pose = self.transforms.lookup(self.base_frame, frame_id)
            try:
                self._camera = None if pose is None else PinholeCamera(np.asarray(self.info.k, float).reshape(3, 3), pose)
            except ValueError:
                return None
        return self._camera


main = main_for(KeypointNode)
