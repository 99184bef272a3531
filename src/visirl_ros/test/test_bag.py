"""rosbag2 bags through rosbags: round trips in both storages, schemas from the workspace, bad bags."""

import shutil

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from visirl_msgs.msg import Keypoints

from visirl_ros.bag import BagError, BagReader, BagWriter, find_msg_file, make_qos, workspace_typestore
from visirl_ros.convert import keypoints_to_msg


def _keypoint_msgs(n):
    rng = np.random.default_rng(3)
    out = []
    for i in range(n):
        m = keypoints_to_msg(rng.uniform(0, 64, size=(8, 3)), 64, 64)
        m.header.stamp.sec = i
        out.append(m)
    return out


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_round_trip(tmp_path, storage):
    msgs = _keypoint_msgs(50)
    joints = JointState(name=["j1"], position=[0.5], velocity=[0.0])  # empty effort: Fast CDR quirk
    with BagWriter(tmp_path / "bag", storage) as bag:
        bag.add_topic("/keypoints", "visirl_msgs/msg/Keypoints", [make_qos()])
        bag.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        for i, m in enumerate(msgs):
            bag.write("/keypoints", 1_000 + i, serialize_message(m))
        bag.write("/joint_states", 5_000, serialize_message(joints))
    with BagReader(tmp_path / "bag") as reader:
        assert reader.storage == storage
        assert reader.message_count == 51 and reader.verify() == 51
        topics = reader.topics()
        assert topics["/keypoints"].type == "visirl_msgs/msg/Keypoints" and topics["/keypoints"].count == 50
        got = [deserialize_message(m.data, Keypoints) for m in reader.messages(["/keypoints"])]
        assert reader.start_ns == 1_000 and reader.end_ns == 5_000
    assert got == msgs


def test_mcap_readable_without_our_code(tmp_path):
    """The MCAP file carries the schemas: mcap-ros2-support decodes our custom type on its own."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    msgs = _keypoint_msgs(5)
    with BagWriter(tmp_path / "bag", "mcap") as bag:
        bag.add_topic("/keypoints", "visirl_msgs/msg/Keypoints")
        for i, m in enumerate(msgs):
            bag.write("/keypoints", i, serialize_message(m))
    (mcap_file,) = (tmp_path / "bag").glob("*.mcap")
    with open(mcap_file, "rb") as f:
        decoded = [d for _s, _c, _m, d in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
    assert [list(d.x) for d in decoded] == [list(m.x) for m in msgs]


def test_custom_type_hash_matches_rosidl():
    """rosbags' RIHS01 hash of our message equals the one rosidl generated at build time."""
    import json

    store = workspace_typestore(["visirl_msgs/msg/Keypoints"])
    json_file = find_msg_file("visirl_msgs/msg/Keypoints").with_suffix(".json")
    generated = json.loads(json_file.read_text())["type_hashes"][0]["hash_string"]
    assert store.hash_rihs01("visirl_msgs/msg/Keypoints") == generated


def test_bad_bags(tmp_path):
    with pytest.raises(BagError, match="no such bag"):
        BagReader(tmp_path / "missing")
    (tmp_path / "plain").mkdir()
    with pytest.raises(BagError, match="not a rosbag2 bag"):
        BagReader(tmp_path / "plain")
    with BagWriter(tmp_path / "bag") as bag:
        bag.add_topic("/keypoints", "visirl_msgs/msg/Keypoints")
        for i, m in enumerate(_keypoint_msgs(200)):
            bag.write("/keypoints", i, serialize_message(m))
    with pytest.raises(BagError, match="already exists"):
        BagWriter(tmp_path / "bag")
    broken = tmp_path / "broken"
    shutil.copytree(tmp_path / "bag", broken)
    (mcap_file,) = broken.glob("*.mcap")
    mcap_file.write_bytes(mcap_file.read_bytes()[: mcap_file.stat().st_size // 2])
    with pytest.raises(BagError, match=str(broken)):
        BagReader(broken).verify()
    mcap_file.unlink()
    with pytest.raises(BagError, match="missing"):
        BagReader(broken)


def test_unknown_type_is_a_clear_error(tmp_path):
    with BagWriter(tmp_path / "bag") as bag:
        with pytest.raises(BagError, match="nope_msgs/msg/Foo"):
            bag.add_topic("/x", "nope_msgs/msg/Foo")
