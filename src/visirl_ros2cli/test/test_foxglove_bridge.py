"""foxglove_bridge: a WebSocket client speaking the Foxglove protocol subscribes to the camera channel and gets
frames of the right size; loopback only; episode status as JSON; bad images are dropped."""

from __future__ import annotations

import json

import numpy as np
import pytest
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image

from visirl_msgs.msg import EpisodeStatus
from visirl_ros.convert import rgb_to_image_msg
from visirl_ros2cli.foxglove_bridge import FoxgloveBridge
from visirl_testing.foxglove_client import FoxgloveClient, protobuf_fields
from visirl_testing.processes import wait_for


@pytest.fixture
def bridge(make_node):
    return make_node(cls=FoxgloveBridge, parameter_overrides=[Parameter("port", value=0)])


@pytest.mark.slow
def test_a_foxglove_client_gets_camera_frames_of_the_right_size_and_episode_status(bridge, make_node, spin_until):
    probe = make_node("fox_probe")
    pub_img = probe.create_publisher(Image, "/camera/image_raw", 10)
    pub_ep = probe.create_publisher(EpisodeStatus, "/visirl/episode", 10)
    client = FoxgloveClient(bridge.port)
    try:
        assert wait_for(lambda: {"/camera/image_raw", "/visirl/episode", "/keypoints/annotations", "/joint_states",
                              "/tf"} <= set(client.channels))
        assert client.channels["/camera/image_raw"]["schemaName"] == "foxglove.RawImage"
        assert client.channels["/visirl/episode"]["encoding"] == "json"
        client.subscribe(1, "/camera/image_raw")
        client.subscribe(2, "/visirl/episode")
        rgb = np.zeros((48, 80, 3), np.uint8)
        rgb[10:20, 30:40] = (255, 0, 0)

        def publish_and_check() -> bool:
            msg = rgb_to_image_msg(rgb)
            msg.header.stamp.sec = 5
            pub_img.publish(msg)
            pub_ep.publish(EpisodeStatus(episode=3, seed=7, step=12, phase="policy"))
            return len(client.messages.get(1, [])) >= 3 and len(client.messages.get(2, [])) >= 1

        assert spin_until(publish_and_check, timeout=20)
        log_time, payload = client.messages[1][0]
        fields = protobuf_fields(payload)  # foxglove.RawImage: width 2, height 3, encoding 4, step 5, data 6
        assert (fields[2], fields[3], fields[4], fields[5]) == (80, 48, b"rgb8", 240)
        np.testing.assert_array_equal(np.frombuffer(fields[6], np.uint8).reshape(48, 80, 3), rgb)
        assert log_time == 5_000_000_000
        status = json.loads(client.messages[2][0][1])
        assert status["episode"] == 3 and status["seed"] == 7 and status["phase"] == "policy"
        # A malformed image is dropped and logged once; the bridge keeps serving.
        n = len(client.messages[1])
        bad = rgb_to_image_msg(rgb)
        bad.data = bad.data[:100]
        assert spin_until(lambda: pub_img.publish(bad) or bridge.bad.counts, timeout=10)
        assert spin_until(lambda: publish_and_check() and len(client.messages[1]) > n + 2, timeout=10)
    finally:
        client.close()


def test_the_overlay_is_subscribed_only_while_a_client_watches_it(bridge, make_node, spin_until, spin_for):
    probe = make_node("fox_overlay_probe")
    pub = probe.create_publisher(Image, "/keypoints/image", 10)
    client = FoxgloveClient(bridge.port)
    try:
        assert wait_for(lambda: "/keypoints/image" in client.channels)
        spin_for(0.8)  # a window in which nobody watches the overlay
        assert bridge.sub_overlay is None
        client.subscribe(5, "/keypoints/image")
        assert spin_until(lambda: bridge.sub_overlay is not None, timeout=5)
        overlay = rgb_to_image_msg(np.full((256, 256, 3), 7, np.uint8))
        assert spin_until(lambda: pub.publish(overlay) or len(client.messages.get(5, [])) >= 2, timeout=10)
        fields = protobuf_fields(client.messages[5][0][1])
        assert (fields[2], fields[3]) == (256, 256)
    finally:
        client.close()


def test_only_loopback_addresses_are_served(make_node):
    with pytest.raises(ValueError, match="not a loopback address"):
        make_node(cls=FoxgloveBridge, parameter_overrides=[Parameter("host", value="0.0.0.0"),
                                                           Parameter("port", value=0)])
