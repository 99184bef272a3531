"""foxglove_bridge: the live graph in the Foxglove app, over the Foxglove WebSocket protocol (Foxglove SDK).

Serves on ws://127.0.0.1:PORT (loopback only: the network rule), so a user opens Foxglove, "Open connection",
Foxglove WebSocket, ws://localhost:8765, and watches. Channels (foxglove schemas, protobuf; JSON where noted):

  /camera/image_raw          foxglove.RawImage        the scene camera (rgb8)
  /wrist_camera/image_raw    foxglove.RawImage        the wrist camera (when sim_node renders it)
  /keypoints/annotations     foxglove.ImageAnnotations the detector's keypoints on the camera image (circles,
                                                      radius by intensity, numbered): pick it as the image
                                                      panel's annotation layer
  /keypoints/image           foxglove.RawImage        keypoint_node's own overlay (4x, drawn); subscribed on the
                                                      ROS side only while a Foxglove client watches it, since
                                                      keypoint_node renders it only while someone subscribes
  /joint_states              foxglove.JointStates     the Panda's 9 joints
  /tf                        foxglove.FrameTransforms world -> gripper, small_cube, big_cube (from
                                                      /visirl/privileged), for the 3D panel
  /visirl/scene              foxglove.SceneUpdate     the two cubes as boxes and the gripper as a sphere
  /visirl/episode            JSON                     episode, seed, step, phase, done, success, reason
  /mpc/plan                  JSON                     each decision: mode, plan_ms, the command

A message is converted only while a Foxglove client subscribes to its channel. Parameters: port (8765),
host (127.0.0.1; only a loopback address is accepted), cube_sizes ([small, big] m, for the scene).
"""

from __future__ import annotations

import ipaddress
import json

import numpy as np
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Image, JointState

from visirl_msgs.msg import EpisodeStatus, Keypoints, PlanStatus, PrivilegedState
from visirl_ros.convert import MessageError, image_msg_to_rgb, stamp_to_ns
from visirl_ros.params import declare, freeze_parameters, warn_unknown_overrides
from visirl_compute.log_once import LogOnce
from visirl_ros.node import main_for

COLORS = [(1, 1, 0), (0, 1, 1), (1, 0, 1), (0, 1, 0), (1, 0.5, 0), (0, 0.5, 1), (1, 1, 1), (0.5, 1, 0.5)]


def _timestamp(stamp):
    from foxglove.messages import Timestamp

    return Timestamp(sec=int(stamp.sec), nsec=int(stamp.nanosec))


class FoxgloveBridge(Node):
    def __init__(self, **node_kwargs) -> None:
        super().__init__("foxglove_bridge", **node_kwargs)
        import foxglove
        from foxglove.channels import (FrameTransformsChannel, ImageAnnotationsChannel, JointStatesChannel,
                                       RawImageChannel, SceneUpdateChannel)

        port = int(declare(self, "port", 8765, "WebSocket port (0: any free port, logged)"))
        host = str(declare(self, "host", "127.0.0.1", "address to serve on: loopback only (127.0.0.1, ::1)"))
        sizes = [float(v) for v in declare(self, "cube_sizes", [0.05, 0.09], "small and big cube edge (m)")]
        warn_unknown_overrides(self)
        freeze_parameters(self)
        try:
            loopback = ipaddress.ip_address(host).is_loopback
        except ValueError:
            loopback = host == "localhost"
        if not loopback:
            raise ValueError(f"foxglove_bridge: host {host!r} is not a loopback address: the graph's traffic stays on "
                             "this machine (use 127.0.0.1 and an SSH tunnel to watch from elsewhere)")
        if not 0 <= port < 65536:
            raise ValueError(f"foxglove_bridge: port {port} out of range")
        self.sizes = sizes
        self.bad = LogOnce(self.get_logger())
        self.ch_image = RawImageChannel("/camera/image_raw")
        self.ch_wrist = RawImageChannel("/wrist_camera/image_raw")
        self.ch_kp = ImageAnnotationsChannel("/keypoints/annotations")
        self.ch_overlay = RawImageChannel("/keypoints/image")
        self.ch_joints = JointStatesChannel("/joint_states")
        self.ch_tf = FrameTransformsChannel("/tf")
        self.ch_scene = SceneUpdateChannel("/visirl/scene")
        self.ch_episode = foxglove.Channel("/visirl/episode", message_encoding="json")
        self.ch_plan = foxglove.Channel("/mpc/plan", message_encoding="json")
        self.server = foxglove.start_server(name="visirl", host=host, port=port)
        self.port = self.server.port
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.create_subscription(Image, "/camera/image_raw", lambda m: self.on_image(m, self.ch_image),
                                 qos_profile_sensor_data)
        self.create_subscription(Image, "/wrist_camera/image_raw", lambda m: self.on_image(m, self.ch_wrist),
                                 qos_profile_sensor_data)
        self.create_subscription(Keypoints, "/keypoints", self.on_keypoints, reliable)
        self.create_subscription(JointState, "/joint_states", self.on_joints, reliable)
        self.create_subscription(PrivilegedState, "/visirl/privileged", self.on_privileged, reliable)
        self.create_subscription(EpisodeStatus, "/visirl/episode", self.on_episode, reliable)
        self.create_subscription(PlanStatus, "/mpc/plan", self.on_plan, reliable)
        self.sub_overlay = None
        self.create_timer(0.5, self.watch_overlay)
        self.get_logger().info(f"foxglove_bridge: serving ws://{host}:{self.port} (open it in Foxglove: "
                               "Open connection > Foxglove WebSocket)")

    def watch_overlay(self) -> None:
        """Subscribe /keypoints/image while a Foxglove client watches its channel (keypoint_node renders it only
        while it has a subscriber: 384 px frames at 30 Hz are not free on a small machine)."""
        watched = self.ch_overlay.has_sinks()
        if watched and self.sub_overlay is None:
            self.sub_overlay = self.create_subscription(Image, "/keypoints/image",
                                                        lambda m: self.on_image(m, self.ch_overlay), 10)
        elif not watched and self.sub_overlay is not None:
            self.destroy_subscription(self.sub_overlay)
            self.sub_overlay = None

    # --- conversions ---------------------------------------------------------------------------

    def on_image(self, msg: Image, channel) -> None:
        if not channel.has_sinks():
            return
        from foxglove.messages import RawImage

        try:
            rgb = image_msg_to_rgb(msg)
        except MessageError as exc:
            self.bad(exc.kind, f"dropped an image: {exc}")
            return
        channel.log(RawImage(timestamp=_timestamp(msg.header.stamp), frame_id=msg.header.frame_id,
                             width=rgb.shape[1], height=rgb.shape[0], encoding="rgb8", step=rgb.shape[1] * 3,
                             data=rgb.tobytes()), log_time=stamp_to_ns(msg.header.stamp))

    def on_keypoints(self, msg: Keypoints) -> None:
        if not self.ch_kp.has_sinks():
            return
        from foxglove.messages import (CircleAnnotation, Color, ImageAnnotations, Point2, TextAnnotation)

        n = min(len(msg.x), len(msg.y), len(msg.intensity))
        ts = _timestamp(msg.header.stamp)
        circles, texts = [], []
        for k in range(n):
            x, y, i = float(msg.x[k]), float(msg.y[k]), float(msg.intensity[k])
            if not all(np.isfinite([x, y, i])):
                self.bad("nan", "keypoints with NaN / inf: not drawn")
                return
            r, g, b = COLORS[k % len(COLORS)]
            circles.append(CircleAnnotation(timestamp=ts, position=Point2(x=x, y=y), diameter=2 + 4 * max(0.0, i),
                                            thickness=1.0, outline_color=Color(r=r, g=g, b=b, a=1.0),
                                            fill_color=Color(r=r, g=g, b=b, a=0.2)))
            texts.append(TextAnnotation(timestamp=ts, position=Point2(x=x + 2, y=y - 2), text=str(k), font_size=6.0,
                                        text_color=Color(r=r, g=g, b=b, a=1.0),
                                        background_color=Color(r=0, g=0, b=0, a=0.0)))
        self.ch_kp.log(ImageAnnotations(circles=circles, texts=texts), log_time=stamp_to_ns(msg.header.stamp))

    def on_joints(self, msg: JointState) -> None:
        if not self.ch_joints.has_sinks():
            return
        from foxglove.messages import JointState as FgJoint
        from foxglove.messages import JointStates

        joints = [FgJoint(name=n, position=float(p),
                          velocity=float(msg.velocity[i]) if i < len(msg.velocity) else None,
                          effort=float(msg.effort[i]) if i < len(msg.effort) else None)
                  for i, (n, p) in enumerate(zip(msg.name, msg.position))]
        self.ch_joints.log(JointStates(timestamp=_timestamp(msg.header.stamp), joints=joints),
                           log_time=stamp_to_ns(msg.header.stamp))

    def on_privileged(self, msg: PrivilegedState) -> None:
        if not (self.ch_tf.has_sinks() or self.ch_scene.has_sinks()):
            return
        from foxglove.messages import (Color, CubePrimitive, FrameTransform, FrameTransforms, Pose, Quaternion,
                                       SceneEntity, SceneUpdate, SpherePrimitive, Vector3)

        ts, log_time = _timestamp(msg.header.stamp), stamp_to_ns(msg.header.stamp)
        tfs, cubes, spheres = [], [], []
        for name, p in zip(msg.names, msg.poses):
            t = Vector3(x=p.position.x, y=p.position.y, z=p.position.z)
            q = Quaternion(x=p.orientation.x, y=p.orientation.y, z=p.orientation.z, w=p.orientation.w)
            tfs.append(FrameTransform(timestamp=ts, parent_frame_id="world", child_frame_id=name, translation=t,
                                      rotation=q))
            pose = Pose(position=t, orientation=q)
            if name in ("small_cube", "big_cube"):
                s = self.sizes[0] if name == "small_cube" else self.sizes[1]
                color = Color(r=0.85, g=0.1, b=0.1, a=1.0) if name == "small_cube" else Color(r=0.2, g=0.4, b=0.9, a=1.0)
                cubes.append(CubePrimitive(pose=pose, size=Vector3(x=s, y=s, z=s), color=color))
            elif name == "gripper":
                spheres.append(SpherePrimitive(pose=pose, size=Vector3(x=0.02, y=0.02, z=0.02),
                                               color=Color(r=1.0, g=0.8, b=0.0, a=1.0)))
        if self.ch_tf.has_sinks():
            self.ch_tf.log(FrameTransforms(transforms=tfs), log_time=log_time)
        if self.ch_scene.has_sinks():
            self.ch_scene.log(SceneUpdate(entities=[SceneEntity(timestamp=ts, frame_id="world", id="scene",
                                                                cubes=cubes, spheres=spheres)]), log_time=log_time)

    def on_episode(self, msg: EpisodeStatus) -> None:
        if self.ch_episode.has_sinks():
            self.ch_episode.log(json.dumps({"episode": msg.episode, "seed": msg.seed, "step": msg.step,
                                            "phase": msg.phase, "done": msg.done, "success": msg.success,
                                            "reason": msg.reason}).encode(), log_time=stamp_to_ns(msg.header.stamp))

    def on_plan(self, msg: PlanStatus) -> None:
        if self.ch_plan.has_sinks():
            self.ch_plan.log(json.dumps({"mode": msg.mode, "episode": msg.episode, "decision": msg.decision,
                                         "plan_ms": round(msg.plan_ms, 3), "command": list(msg.command)}).encode(),
                             log_time=stamp_to_ns(msg.header.stamp))

    def destroy_node(self) -> None:
        try:
            self.server.stop()
        finally:
            super().destroy_node()


main = main_for(FoxgloveBridge)
