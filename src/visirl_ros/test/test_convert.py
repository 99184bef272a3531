"""The one converter between messages and arrays: round trips and every kind of bad input."""

import numpy as np
import pytest
from sensor_msgs.msg import Image, JointState

from visirl_ros.convert import (MessageError, arrays_to_joint_state, depth_msg_to_array, depth_to_image_msg,
                                  image_msg_to_rgb, joint_state_to_arrays,
                                  keypoints_to_msg, msg_to_keypoints, ns_to_stamp, rgb_to_image_msg, stamp_to_ns)


def test_keypoints_round_trip():
    kp = np.random.default_rng(0).uniform(0, 64, size=(10, 3)).astype(np.float32)
    msg = keypoints_to_msg(kp, 64, 48)
    assert (msg.width, msg.height) == (64, 48)
    np.testing.assert_array_equal(msg_to_keypoints(msg, expected_k=10), kp)


@pytest.mark.parametrize("change,kind", [
    (lambda m: setattr(m, "y", [1.0]), "length"),
    (lambda m: setattr(m, "x", [float("nan")] * 4), "nan"),
    (lambda m: setattr(m, "intensity", [float("inf")] * 4), "nan"),
])
def test_bad_keypoints(change, kind):
    msg = keypoints_to_msg(np.ones((4, 3)), 8, 8)
    change(msg)
    with pytest.raises(MessageError) as err:
        msg_to_keypoints(msg)
    assert err.value.kind == kind


def test_keypoints_wrong_count():
    with pytest.raises(MessageError) as err:
        msg_to_keypoints(keypoints_to_msg(np.ones((4, 3)), 8, 8), expected_k=8)
    assert err.value.kind == "count"


def test_a_controller_of_3d_keypoints_reads_the_points_and_refuses_a_message_without_them():
    from visirl_ros.convert import msg_to_observed

    kp = np.random.default_rng(2).uniform(0, 64, size=(4, 3)).astype(np.float32)
    pts = np.random.default_rng(3).uniform(-1, 1, size=(4, 3)).astype(np.float32)
    msg = keypoints_to_msg(kp, 64, 64, points=pts, points_frame_id="panda_link0")
    np.testing.assert_array_equal(msg_to_observed(msg, expected_k=4), kp)
    np.testing.assert_allclose(msg_to_observed(msg, expected_k=4, points=True), pts)
    with pytest.raises(MessageError) as err:
        msg_to_observed(keypoints_to_msg(kp, 64, 64), expected_k=4, points=True)
    assert err.value.kind == "missing" and "use_depth" in str(err.value)


def test_image_round_trip_and_encodings():
    rgb = np.random.default_rng(1).integers(0, 255, size=(6, 5, 3), dtype=np.uint8)
    np.testing.assert_array_equal(image_msg_to_rgb(rgb_to_image_msg(rgb)), rgb)
    bgr = Image(height=6, width=5, encoding="bgr8", step=15, data=rgb[:, :, ::-1].tobytes())
    np.testing.assert_array_equal(image_msg_to_rgb(bgr), rgb)
    rgba = np.concatenate([rgb, np.full((6, 5, 1), 255, np.uint8)], axis=2)
    np.testing.assert_array_equal(
        image_msg_to_rgb(Image(height=6, width=5, encoding="rgba8", step=20, data=rgba.tobytes())), rgb)
    mono = Image(height=6, width=5, encoding="mono8", step=5, data=rgb[:, :, 0].tobytes())
    np.testing.assert_array_equal(image_msg_to_rgb(mono), np.repeat(rgb[:, :, :1], 3, axis=2))


def test_image_with_row_padding():
    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    padded = np.zeros((2, 12), np.uint8)
    padded[:, :9] = rgb.reshape(2, 9)
    msg = Image(height=2, width=3, encoding="rgb8", step=12, data=padded.tobytes())
    np.testing.assert_array_equal(image_msg_to_rgb(msg), rgb)


@pytest.mark.parametrize("msg,kind", [
    (Image(height=2, width=2, encoding="yuv422", step=4, data=bytes(8)), "encoding"),
    (Image(height=2, width=2, encoding="rgb8", step=6, data=bytes(7)), "truncated"),
    (Image(height=0, width=2, encoding="rgb8", step=6, data=b""), "size"),
    (Image(height=2, width=2, encoding="rgb8", step=2, data=bytes(12)), "size"),
])
def test_bad_images(msg, kind):
    with pytest.raises(MessageError) as err:
        image_msg_to_rgb(msg)
    assert err.value.kind == kind


def test_image_expected_size():
    with pytest.raises(MessageError) as err:
        image_msg_to_rgb(rgb_to_image_msg(np.zeros((4, 4, 3), np.uint8)), expected_hw=(8, 8))
    assert err.value.kind == "size"


def test_depth_images_in_metres_and_millimetres():
    depth = np.random.default_rng(2).uniform(0.3, 3.0, size=(4, 5)).astype(np.float32)
    depth[0, 0] = 0.0
    np.testing.assert_array_equal(depth_msg_to_array(depth_to_image_msg(depth), expected_hw=(4, 5)), depth)
    mm = np.round(depth * 1000).astype(np.uint16)
    padded = np.zeros((4, 6), np.uint16)
    padded[:, :5] = mm
    msg = Image(height=4, width=5, encoding="16UC1", step=12, data=padded.tobytes())
    np.testing.assert_allclose(depth_msg_to_array(msg), mm / 1000.0, atol=1e-6)
    big = Image(height=4, width=5, encoding="16UC1", step=10, is_bigendian=1, data=mm.astype(">u2").tobytes())
    np.testing.assert_allclose(depth_msg_to_array(big), mm / 1000.0, atol=1e-6)
    nan = depth.copy()
    nan[1, 1] = np.nan
    assert depth_msg_to_array(depth_to_image_msg(nan))[1, 1] == 0.0  # NaN: no reading


@pytest.mark.parametrize("msg,kind", [
    (Image(height=2, width=2, encoding="rgb8", step=6, data=bytes(12)), "encoding"),
    (Image(height=2, width=2, encoding="32FC1", step=8, data=bytes(15)), "truncated"),
    (Image(height=2, width=2, encoding="32FC1", step=4, data=bytes(16)), "size"),
])
def test_bad_depth_images(msg, kind):
    with pytest.raises(MessageError) as err:
        depth_msg_to_array(msg)
    assert err.value.kind == kind


def test_joint_state_reorders_and_validates():
    msg = arrays_to_joint_state(["b", "a", "c"], [2.0, 1.0, 3.0], [0.2, 0.1, 0.3])
    ja = joint_state_to_arrays(msg, expected_names=["a", "b"])
    assert ja.names == ["a", "b"]
    np.testing.assert_array_equal(ja.position, [1.0, 2.0])
    np.testing.assert_array_equal(ja.velocity, [0.1, 0.2])
    for bad, kind in [(JointState(name=["a"], position=[1.0, 2.0]), "length"),
                      (JointState(name=["a"], position=[float("nan")]), "nan")]:
        with pytest.raises(MessageError) as err:
            joint_state_to_arrays(bad)
        assert err.value.kind == kind
    with pytest.raises(MessageError) as err:
        joint_state_to_arrays(msg, expected_names=["z"])
    assert err.value.kind == "names"


def test_stamps():
    ns = 1_700_000_000_123_456_789
    assert stamp_to_ns(ns_to_stamp(ns)) == ns
