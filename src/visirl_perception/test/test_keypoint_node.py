"""keypoint_node in-process: a real rendered image in, a Keypoints message out; bad images dropped."""

import numpy as np
import pytest
import torch
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image

from visirl_msgs.msg import Keypoints
from visirl_perception.keypoint_net import KeypointConfig, Transporter
from visirl_perception.keypoint_node import KeypointNode
from visirl_perception.train import CHECKPOINT_KIND
from visirl_sim.panda_env import PandaPickPlaceEnv
from visirl_compute.checkpoint import save_checkpoint
from visirl_ros.convert import rgb_to_image_msg


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    cfg = KeypointConfig(num_keypoints=6, image_size=64)
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("kp") / "kp.safetensors"
    from dataclasses import asdict

    save_checkpoint(path, CHECKPOINT_KIND, Transporter(cfg), {"model": asdict(cfg), "train": {}}, 0)
    return path


@pytest.fixture(scope="module")
def frame():
    with PandaPickPlaceEnv() as env:
        return env.reset(3).rgb


def _setup(make_node, checkpoint):
    node = make_node(cls=KeypointNode, parameter_overrides=[Parameter("checkpoint", value=str(checkpoint))])
    probe = make_node("probe")
    got = []
    probe.create_subscription(Keypoints, "/keypoints", got.append, 10)
    pub = probe.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data)
    return node, probe, pub, got


def test_rendered_image_becomes_keypoints(make_node, spin_until, checkpoint, frame):
    node, probe, pub, got = _setup(make_node, checkpoint)
    msg = rgb_to_image_msg(frame)
    msg.header.frame_id, msg.header.stamp.sec, msg.header.stamp.nanosec = "camera", 12, 345
    assert spin_until(lambda: pub.get_subscription_count() > 0 and probe.count_publishers("/keypoints") > 0)

    def publish_and_check():
        pub.publish(msg)
        return bool(got)

    assert spin_until(publish_and_check)
    kp = got[0]
    assert (kp.width, kp.height) == (64, 64) and len(kp.x) == len(kp.y) == len(kp.intensity) == 6
    assert kp.header.frame_id == "camera" and (kp.header.stamp.sec, kp.header.stamp.nanosec) == (12, 345)
    assert all(0 <= v <= 64 for v in list(kp.x) + list(kp.y)) and all(0 <= i <= 1 for i in kp.intensity)
    np.testing.assert_allclose(np.stack([kp.x, kp.y, kp.intensity], 1), node.detect(frame), rtol=1e-5)


def test_bad_images_are_dropped_once_logged_and_bgr_is_converted(make_node, spin_until, checkpoint, frame):
    node, probe, pub, got = _setup(make_node, checkpoint)
    assert spin_until(lambda: pub.get_subscription_count() > 0)
    bad = [
        Image(height=64, width=64, encoding="yuv422", step=128, data=bytes(64 * 128)),
        Image(height=32, width=32, encoding="rgb8", step=96, data=bytes(32 * 96)),
        Image(height=64, width=64, encoding="rgb8", step=192, data=bytes(100)),
    ]
    bgr = Image(height=64, width=64, encoding="bgr8", step=192, data=frame[:, :, ::-1].tobytes())

    for m, kind in zip(bad, ["encoding", "size", "truncated"]):
        # Best-effort (sensor-data) delivery: publish until this kind has been seen and dropped.
        assert spin_until(lambda m=m, kind=kind: pub.publish(m) or node.bad.counts.get(kind, 0) >= 1), kind
    assert not got  # nothing was published for them
    assert spin_until(lambda: pub.publish(bgr) or bool(got))  # and the node still works
    assert set(node.bad.counts) == {"encoding", "size", "truncated"}
    np.testing.assert_allclose(np.stack([got[-1].x, got[-1].y, got[-1].intensity], 1), node.detect(frame), rtol=1e-5)


def test_missing_checkpoint_is_a_clear_error(make_node, tmp_path):
    with pytest.raises(ValueError, match="nope.safetensors"):
        make_node(cls=KeypointNode, parameter_overrides=[Parameter("checkpoint", value=str(tmp_path / "nope.safetensors"))])
    with pytest.raises(ValueError, match="checkpoint"):
        make_node(cls=KeypointNode)


def test_two_view_images_become_keypoints_of_both_views(make_node, spin_until, tmp_path, frame):
    """A two-camera detector takes the simulator's side-by-side image and publishes K keypoints in its pixels;
    a one-camera image is the wrong size for it and is dropped."""
    from dataclasses import asdict

    from visirl_sim.config import SimConfig

    cfg = KeypointConfig(num_keypoints=6, image_size=64, views=2)
    torch.manual_seed(0)
    path = tmp_path / "kp2.safetensors"
    save_checkpoint(path, CHECKPOINT_KIND, Transporter(cfg), {"model": asdict(cfg), "train": {}}, 0)
    with PandaPickPlaceEnv(SimConfig(camera_views=2)) as env:
        two = env.reset(3).rgb
    node, probe, pub, got = _setup(make_node, path)
    assert spin_until(lambda: pub.get_subscription_count() > 0 and probe.count_publishers("/keypoints") > 0)
    assert spin_until(lambda: pub.publish(rgb_to_image_msg(frame)) or node.bad.counts.get("size", 0) >= 1)
    assert not got
    assert spin_until(lambda: pub.publish(rgb_to_image_msg(two)) or bool(got))
    kp = got[0]
    assert (kp.width, kp.height) == (128, 64) and len(kp.x) == 6
    assert all(0 <= x <= 64 for x in kp.x[:3]) and all(64 <= x <= 128 for x in kp.x[3:])
    np.testing.assert_allclose(np.stack([kp.x, kp.y, kp.intensity], 1), node.detect(two), rtol=1e-5)


def test_with_depth_and_the_calibration_the_keypoints_carry_their_base_frame_points(make_node, spin_until,
                                                                                     checkpoint):
    """An RGB-D frame of the simulator: without CameraInfo and /tf_static the keypoints go out without points
    (logged once); once the calibration is latched, each keypoint carries the point that its pixel and the
    depth image give in panda_link0, and a depth image in another encoding is dropped."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import CameraInfo
    from tf2_msgs.msg import TFMessage

    from visirl_perception.keypoints_3d import lift_keypoints
    from visirl_ros.convert import depth_to_image_msg, msg_to_points
    from visirl_sim.config import SimConfig
    from visirl_sim.messages import camera_info_msg, camera_transforms

    sim = SimConfig(image_size=64, render_depth=True)
    with PandaPickPlaceEnv(sim) as env:
        obs = env.reset(3)
    node = make_node(cls=KeypointNode, parameter_overrides=[Parameter("checkpoint", value=str(checkpoint)),
                                                            Parameter("use_depth", value=True)])
    probe = make_node("probe")
    got = []
    probe.create_subscription(Keypoints, "/keypoints", got.append, 10)
    pub_rgb = probe.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data)
    pub_depth = probe.create_publisher(Image, "/camera/depth/image_raw", qos_profile_sensor_data)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    assert spin_until(lambda: pub_rgb.get_subscription_count() > 0 and pub_depth.get_subscription_count() > 0)
    stamp, last = [100], [0.0]

    def send(depth_msg=None):
        """A colour and depth pair of one stamp, at most every 50 ms (best effort: a flood loses pairs)."""
        import time

        if time.monotonic() - last[0] < 0.05:
            return
        last[0] = time.monotonic()
        stamp[0] += 1
        rgb, depth = rgb_to_image_msg(obs.rgb), depth_msg or depth_to_image_msg(obs.depth)
        for m in (rgb, depth):
            m.header.frame_id, m.header.stamp.sec = "camera", stamp[0]
        pub_rgb.publish(rgb)
        pub_depth.publish(depth)

    assert spin_until(lambda: send() or bool(got))
    assert not got[-1].points and got[-1].points_frame_id == "" and node.bad.counts.get("calibration", 0) >= 1
    info = camera_info_msg(sim, "camera")
    probe.create_publisher(CameraInfo, "/camera/camera_info", latched).publish(info)
    probe.create_publisher(TFMessage, "/tf_static", latched).publish(
        TFMessage(transforms=camera_transforms(sim, "camera", info.header.stamp)))
    assert spin_until(lambda: send() or bool(got[-1].points))
    pts = msg_to_points(got[-1], expected_frame="panda_link0")
    kp = node.detect(obs.rgb)
    np.testing.assert_allclose(pts, lift_keypoints(kp, obs.depth, sim.scene_camera().pinhole(64)), atol=1e-5)
    assert np.all((pts[:, 2] > -0.01) & (pts[:, 2] < 1.2))  # on the floor, the cubes or the arm
    bad = Image(height=64, width=64, encoding="mono16", step=128, data=bytes(64 * 128))
    n = len(got)
    assert spin_until(lambda: send(bad) or node.bad.counts.get("encoding", 0) >= 1)
    assert len(got) == n  # dropped
