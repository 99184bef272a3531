"""sim_node: the PyBullet pick-and-place world on the ROS graph.

Publishes (reliable; every step unless noted)
  /camera/image_raw      sensor_msgs/Image rgb8, image_size high, camera_views x image_size wide (views side by side)
  /camera/camera_info    sensor_msgs/CameraInfo (transient local, once; the first view's intrinsics)
  /tf_static             tf2_msgs/TFMessage (transient local, once): world -> panda_link0 (identity) and
                         panda_link0 -> the camera's optical frame (camera_frame_id; camera_frame_id_2 for a
                         second view): the calibration a detector may use
  /camera/depth/image_raw  sensor_msgs/Image 32FC1, metres along the optical axis, registered to the colour
                         image (same camera, size and stamp; only with render_depth)
  /wrist_camera/image_raw  sensor_msgs/Image rgb8, wrist_image_size square (only with wrist_camera)
  /joint_states          sensor_msgs/JointState, 9 joints (panda_joint1..7, panda_finger_joint1..2)
  /clock                 rosgraph_msgs/Clock, sim time (when publish_clock)
  /visirl/episode        visirl_msgs/EpisodeStatus
  /visirl/privileged     visirl_msgs/PrivilegedState: cube and gripper poses, for evaluation and bags only
Subscribes
  /joint_commands        std_msgs/Float64MultiArray: 8 values (7 arm rad + finger m) or 9 (both fingers),
                         ros2_control forward-position-controller style; clamped to the joint limits
  /visirl/expert_phase   std_msgs/String: the controller's phase, copied into EpisodeStatus.phase
Service
  /sim/reset             visirl_msgs/srv/ResetEpisode (seed < 0: next seed)

Modes (parameter `mode`): realtime (steps at control_hz wall clock), fast (as fast as possible, applies
the latest command; in both a command watchdog holds the arm where it is once no command came for
command_timeout s, so a controller that dies cannot leave it executing a stale target), lockstep (after each step waits for a command, up to lockstep_timeout s, so a
controller in another process is in the loop at full speed: what demos and evaluation use; the first
episode starts with the first /sim/reset call).
Every field of SimConfig is a parameter too (see src/visirl_bringup/config/sim.yaml). With `camera_from` (a keypoint
checkpoint) the camera is the one that detector was trained for: its image size, views and camera poses replace
those parameters, so the images always fit the detector.
Scene after scene: with auto_reset the next episode (seed + 1) starts auto_reset_delay s after one ends (or at once
when the controller's /visirl/expert_phase says done).
"""

from __future__ import annotations

import time

import numpy as np
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Float64MultiArray, String
from tf2_msgs.msg import TFMessage

from visirl_msgs.msg import EpisodeStatus, PrivilegedState
from visirl_msgs.srv import ResetEpisode
from visirl_sim.config import SimConfig
from visirl_sim.messages import camera_info_msg, camera_transforms, joint_state_msg, privileged_msg
from visirl_sim.panda_env import Outcome, PandaPickPlaceEnv
from visirl_description.panda import clamp_command, normalize_command
from visirl_ros.convert import depth_to_image_msg, ns_to_stamp, rgb_to_image_msg
from visirl_ros.params import declare, declare_config, freeze_parameters, warn_unknown_overrides
from visirl_compute.log_once import LogOnce
from visirl_ros.node import main_for


def camera_config(config: SimConfig, checkpoint: str) -> SimConfig:
    """`config` with the camera a keypoint checkpoint was trained for: its image size and views (the model config
    in the checkpoint) and the camera_* fields it was trained with (its `cameras`). Read from the checkpoint's
    metadata alone (visirl_perception sits above this package); CheckpointError (one line) if unusable."""
    from visirl_compute.checkpoint import CheckpointError, load_checkpoint
    from visirl_compute.configs import to_dict

    _tensors, meta = load_checkpoint(checkpoint, "keypoints")
    try:
        model = meta["config"]["model"]
        cams = dict(meta["config"].get("cameras", {}))
        camera = {**cams, "image_size": int(model.get("image_size", 64)), "camera_views": int(model.get("views", 1))}
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise CheckpointError(f"{checkpoint}: no camera in the keypoint checkpoint's config ({exc})") from None
    keep = {k: v for k, v in to_dict(config).items() if not k.startswith("camera") and k != "image_size"}
    defaults = {k: v for k, v in to_dict(SimConfig()).items() if k.startswith("camera")}
    return SimConfig.from_mapping({**keep, **defaults, **camera})


MODES = ("realtime", "fast", "lockstep")
RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
#: The small state topics keep 1000 samples for a subscriber that falls behind (8 s in fast mode, 33 s in real
#: time) before a reliable writer overwrites what it has not acknowledged: measured in `bench soak`, a Python
#: subscriber on a saturated 2-core machine lagged past 100.
RELIABLE_STATE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


class SimNode(Node):
    def __init__(self, **node_kwargs) -> None:
        super().__init__("sim_node", **node_kwargs)
        self.config = declare_config(self, SimConfig)
        camera_from = str(declare(self, "camera_from", "",
                                  "a keypoint checkpoint: render the camera it was trained for (image size, views, "
                                  "poses), overriding those parameters ('' = the parameters as given)"))
        if camera_from:
            self.config = camera_config(self.config, camera_from)
        self.mode = declare(self, "mode", "realtime", "realtime | fast | lockstep (see the node's docstring)")
        if self.mode not in MODES:
            raise ValueError(f"sim_node: mode must be one of {', '.join(MODES)}, got '{self.mode}'")
        self.next_seed = int(declare(self, "seed", 0, "seed of the first episode (then +1 per reset)"))
        self.publish_clock = bool(declare(self, "publish_clock", True,
                                          "publish /clock and stamp everything with sim time (else wall time)"))
        self.lockstep_timeout = float(declare(self, "lockstep_timeout", 1.0,
                                              "lockstep: seconds to wait for a command before stepping anyway "
                                              "(0: wait until a command or a reset comes)"))
        self.auto_reset = bool(declare(self, "auto_reset", False,
                                       "start the next episode (next seed) by itself auto_reset_delay s after one "
                                       "ends, or as soon as the controller says done"))
        self.auto_reset_delay = float(declare(self, "auto_reset_delay", 2.0,
                                              "auto_reset: seconds between the end of an episode and the next one"))
        self.command_timeout = float(declare(
            self, "command_timeout", 0.4,
            "realtime / fast: with no command for this long (s) the arm holds its measured position (the fingers "
            "keep their last command); 0: keep executing the last command"))
        self.frame_id = str(declare(self, "camera_frame_id", "camera", "frame_id of the image and camera_info"))
        self.wait_subscribers = int(declare(
            self, "lockstep_wait_subscribers", 1,
            "lockstep: after a reset, publish the first step only once /joint_states, /visirl/episode and "
            "/visirl/privileged have this many matched subscriptions, the image one, and /joint_commands a "
            "matched publisher (so nobody misses it)"))
        self.stop_at_done = bool(declare(
            self, "lockstep_stop_at_done", False,
            "lockstep: once an episode has ended, ignore commands until the next /sim/reset (the end step is the "
            "last one published), so an evaluator can reset without the old episode's last command stepping the "
            "new one"))
        if self.lockstep_timeout < 0 or self.command_timeout < 0 or self.auto_reset_delay < 0:
            raise ValueError("sim_node: lockstep_timeout, command_timeout and auto_reset_delay must be >= 0")

        warn_unknown_overrides(self)
        freeze_parameters(self)
        self.bad = LogOnce(self.get_logger())
        self.pub_image = self.create_publisher(Image, "/camera/image_raw", RELIABLE)
        self.pub_info = self.create_publisher(CameraInfo, "/camera/camera_info", LATCHED)
        self.pub_tf_static = self.create_publisher(TFMessage, "/tf_static", LATCHED)
        self.pub_depth = (self.create_publisher(Image, "/camera/depth/image_raw", RELIABLE)
                          if self.config.render_depth else None)
        self.pub_wrist = (self.create_publisher(Image, "/wrist_camera/image_raw", RELIABLE)
                          if self.config.wrist_camera else None)
        self.pub_joints = self.create_publisher(JointState, "/joint_states", RELIABLE_STATE)
        self.pub_clock = self.create_publisher(Clock, "/clock", RELIABLE) if self.publish_clock else None
        self.pub_episode = self.create_publisher(EpisodeStatus, "/visirl/episode", RELIABLE_STATE)
        self.pub_privileged = self.create_publisher(PrivilegedState, "/visirl/privileged", RELIABLE_STATE)
        self.sub_cmd = self.create_subscription(Float64MultiArray, "/joint_commands", self.on_command, RELIABLE)
        self.create_subscription(String, "/visirl/expert_phase", self.on_phase, RELIABLE)
        self.create_service(ResetEpisode, "/sim/reset", self.on_reset)

        self.env = PandaPickPlaceEnv(self.config)
        self.dt_ns = 1_000_000_000 // self.config.control_hz
        self.total_steps = 0  # sim time = total_steps * dt, monotonic across episodes
        self.episode = -1
        self.phase = "running"
        self.pending_command: np.ndarray | None = None
        self.first_step_pending = False
        self.fresh_command = False
        self.waiting_since = time.monotonic()
        self.last_command_at: float | None = None  # monotonic time of the last valid command
        self.holding = False
        self.done_at: float | None = None  # monotonic time the current episode ended
        # Lockstep runs are orchestrated: the first episode starts with the first /sim/reset, so no command
        # meant for an earlier episode can step a new one.
        if self.mode == "lockstep":
            self.obs = self.env.reset(self.next_seed)
            self.outcome = Outcome(False, False, "")
            self.seed = self.next_seed
        else:
            self.start_episode(self.next_seed)
        self.pub_info.publish(self._camera_info())
        self.pub_tf_static.publish(TFMessage(transforms=camera_transforms(self.config, self.frame_id, self._stamp())))

        period = 1.0 / self.config.control_hz if self.mode == "realtime" else 0.0
        if self.mode == "lockstep":
            self.timer = self.create_timer(0.005, self.on_lockstep_watchdog)
        else:
            self.timer = self.create_timer(period, self.step_once)
        self.get_logger().info(
            f"sim_node: {self.mode} mode, {self.config.camera_views} x {self.config.image_size}px camera at {self.config.control_hz} Hz, "
            f"episode {self.episode} seed {self.seed}")

    # --- episodes ------------------------------------------------------------------------

    def start_episode(self, seed: int) -> None:
        self.seed = int(seed)
        self.next_seed = self.seed + 1
        self.episode += 1
        if self.episode > 0:
            self.total_steps += 1  # every published step has its own stamp, across episodes too
        self.obs = self.env.reset(self.seed)
        self.outcome = Outcome(False, False, "")
        self.phase = "running"
        self.pending_command = None
        self.done_at = None
        if self.mode == "lockstep" and not self._peers_matched():
            self.first_step_pending = True  # published by the watchdog once everyone is matched
        else:
            self.publish_step()

    def _peers_matched(self) -> bool:
        pubs = (self.pub_joints, self.pub_episode, self.pub_privileged)
        return (all(p.get_subscription_count() >= self.wait_subscribers for p in pubs)
                and self.pub_image.get_subscription_count() >= min(1, self.wait_subscribers)
                and self.sub_cmd.get_publisher_count() >= 1)

    def on_reset(self, request, response):
        seed = int(request.seed) if request.seed >= 0 else self.next_seed
        try:
            self.start_episode(seed)
        except Exception as exc:  # a reset must answer, whatever PyBullet says
            response.success, response.message = False, f"reset failed: {exc}"
            return response
        response.success, response.message = True, ""
        response.episode, response.seed = self.episode, self.seed
        return response

    # --- commands ------------------------------------------------------------------------

    def on_command(self, msg: Float64MultiArray) -> None:
        try:
            cmd = normalize_command(msg.data)
        except ValueError as exc:
            kind = "nan" if "NaN" in str(exc) else "length"
            self.bad(kind, f"dropped a joint command: {exc}")
            return
        if self.episode < 0:
            self.bad("not_started", "command before the first /sim/reset (lockstep): ignored", "info")
            return
        if self.mode == "lockstep" and self.stop_at_done and self.outcome.done:
            self.bad("after_done", "commands after the end of an episode are ignored until the next reset "
                     "(lockstep_stop_at_done)", "info")
            return
        clamped, changed = clamp_command(cmd)
        if changed:
            self.bad("clamped", "a joint command was outside the joint limits and was clamped", "info")
        self.pending_command = clamped
        self.fresh_command = True
        self.last_command_at = time.monotonic()
        if self.holding:
            self.holding = False
            self.get_logger().info("commands flow again: the arm follows them")
        if self.mode == "lockstep":
            self.step_once()

    def on_phase(self, msg: String) -> None:
        self.phase = msg.data or "running"
        if self.auto_reset and self.outcome.done and self.phase == "done":
            self.start_episode(self.next_seed)

    def on_lockstep_watchdog(self) -> None:
        if self.episode < 0:
            return  # lockstep before the first reset
        if self.first_step_pending:
            if self._peers_matched():
                self.first_step_pending = False
                self.publish_step()
            return
        if self.stop_at_done and self.outcome.done:
            return
        if self.lockstep_timeout and time.monotonic() - self.waiting_since > self.lockstep_timeout:
            self.bad("lockstep_timeout", f"no command within {self.lockstep_timeout:g} s: stepping anyway", "info")
            self.step_once()

    # --- stepping ------------------------------------------------------------------------

    def _command_watchdog(self) -> None:
        """realtime / fast: once no command came for command_timeout s, hold the arm at its measured position
        (the fingers keep their last command, so a grasped cube stays grasped)."""
        if not self.command_timeout or self.last_command_at is None or self.holding:
            return
        if time.monotonic() - self.last_command_at > self.command_timeout:
            q = self.obs.joint_position
            finger = self.env._command[7] if getattr(self.env, "_command", None) is not None else q[7]
            self.pending_command, _ = clamp_command(np.concatenate([q[:7], [finger]]))
            self.holding = True
            self.get_logger().warning(f"no joint command for {self.command_timeout:g} s: holding the arm where it is")

    def step_once(self) -> None:
        if self.mode != "lockstep":
            self._command_watchdog()
            if (self.auto_reset and self.done_at is not None
                    and time.monotonic() - self.done_at >= self.auto_reset_delay):
                self.start_episode(self.next_seed)
                return
        command, self.fresh_command = self.pending_command, False
        self.obs, outcome = self.env.step(command)
        self.pending_command = None if self.mode == "lockstep" else self.pending_command
        self.total_steps += 1
        if not self.outcome.done:
            self.outcome = outcome  # the first end of an episode sticks until the next reset
            if outcome.done:
                self.done_at = time.monotonic()
                self.get_logger().info(f"episode {self.episode} (seed {self.seed}) ended: "
                                       f"{'success' if outcome.success else 'failure'}"
                                       f"{'' if outcome.success else f' ({outcome.reason})'} after {self.env.step_count} steps")
        self.publish_step()

    def _stamp(self):
        if self.publish_clock:
            return ns_to_stamp(self.total_steps * self.dt_ns)
        return self.get_clock().now().to_msg()

    def _camera_info(self) -> CameraInfo:
        info = camera_info_msg(self.config, self.frame_id)
        info.header.stamp = self._stamp()
        return info

    def publish_step(self) -> None:
        """Publish the current step; joint_states go last (a controller acts when it has them all)."""
        stamp = self._stamp()
        if self.pub_clock is not None:
            self.pub_clock.publish(Clock(clock=stamp))
        priv = privileged_msg(self.env.privileged())
        priv.header.stamp, priv.header.frame_id = stamp, "world"
        self.pub_privileged.publish(priv)
        status = EpisodeStatus(episode=self.episode, seed=self.seed, step=self.env.step_count, phase=self.phase,
                               done=self.outcome.done, success=self.outcome.success, reason=self.outcome.reason)
        status.header.stamp, status.header.frame_id = stamp, "world"
        self.pub_episode.publish(status)
        image = rgb_to_image_msg(self.obs.rgb)
        image.header.stamp, image.header.frame_id = stamp, self.frame_id
        self.pub_image.publish(image)
        if self.pub_depth is not None and self.obs.depth is not None:
            depth = depth_to_image_msg(self.obs.depth)
            depth.header = image.header
            self.pub_depth.publish(depth)
        if self.pub_wrist is not None and self.obs.wrist_rgb is not None:
            wrist = rgb_to_image_msg(self.obs.wrist_rgb)
            wrist.header.stamp, wrist.header.frame_id = stamp, "wrist_camera"
            self.pub_wrist.publish(wrist)
        joints = joint_state_msg(self.obs.joint_position, self.obs.joint_velocity, self.obs.joint_effort)
        joints.header.stamp = stamp
        self.pub_joints.publish(joints)
        self.waiting_since = time.monotonic()

    def destroy_node(self) -> None:
        self.env.close()
        super().destroy_node()


main = main_for(SimNode)
