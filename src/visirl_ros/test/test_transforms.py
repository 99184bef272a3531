"""The static transform buffer: chains, inverses, unknown frames, bad transforms."""

import numpy as np
import pytest
from geometry_msgs.msg import TransformStamped
from scipy.spatial.transform import Rotation

from visirl_ros.convert import MessageError, matrix_to_transform, transform_to_matrix
from visirl_ros.transforms import StaticTransforms


def _pose(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    m = np.eye(4)
    m[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    m[:3, 3] = rng.uniform(-1, 1, 3)
    return m


def _stamped(parent: str, child: str, pose: np.ndarray) -> TransformStamped:
    t = TransformStamped(child_frame_id=child, transform=matrix_to_transform(pose))
    t.header.frame_id = parent
    return t


def test_a_chain_of_static_transforms_is_looked_up_both_ways():
    world_base, base_cam, base_hand = _pose(0), _pose(1), _pose(2)
    np.testing.assert_allclose(transform_to_matrix(matrix_to_transform(base_cam)), base_cam, atol=1e-12)
    tf = StaticTransforms()
    tf.add([_stamped("world", "base", world_base), _stamped("base", "camera", base_cam)])
    assert tf.lookup("base", "hand") is None
    tf.add([_stamped("base", "hand", base_hand)])
    np.testing.assert_allclose(tf.lookup("base", "camera"), base_cam, atol=1e-12)
    np.testing.assert_allclose(tf.lookup("world", "camera"), world_base @ base_cam, atol=1e-12)
    np.testing.assert_allclose(tf.lookup("camera", "hand"), np.linalg.inv(base_cam) @ base_hand, atol=1e-12)
    np.testing.assert_allclose(tf.lookup("camera", "camera"), np.eye(4))
    assert tf.lookup("base", "elsewhere") is None


def test_a_bad_transform_is_refused_and_nothing_of_its_message_is_kept():
    tf = StaticTransforms()
    bad = _stamped("base", "broken", np.eye(4))
    bad.transform.rotation.w = 0.0  # a zero quaternion
    with pytest.raises(MessageError):
        tf.add([_stamped("base", "camera", _pose(3)), bad])
    assert tf.lookup("base", "camera") is None
