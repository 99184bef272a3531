"""bag record/info/play between processes: nothing lost on SIGINT, play reproduces the messages in order."""

import signal
import subprocess

import numpy as np
import pytest
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader
from sensor_msgs.msg import JointState
from visirl_msgs.msg import Keypoints

from visirl_ros.convert import keypoints_to_msg
from visirl_testing.processes import cli_command

N_KEYPOINTS = 300
N_JOINTS = N_KEYPOINTS // 5


def _messages():
    rng = np.random.default_rng(7)
    kps = []
    for i in range(N_KEYPOINTS):
        m = keypoints_to_msg(rng.uniform(0, 64, size=(8, 3)), 64, 64)
        m.header.stamp.sec, m.header.frame_id = i, "camera"
        kps.append(m)
    joints = [JointState(name=["a", "b"], position=[0.01 * i, -0.01 * i], velocity=[0.0, 0.0])
              for i in range(N_JOINTS)]
    return kps, joints


def _record(tmp_path, make_node, spin_until, env, storage):
    """Record /kp and /js from another process, publish everything, SIGINT it; returns bag path, messages."""
    node = make_node("bag_source")
    latched = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    # KEEP_ALL: a burst of 300 must not overwrite samples the recorder has not acknowledged yet (KEEP_LAST would,
    # by DDS design, under load), so "nothing lost" is the recorder's property, not the publisher's luck.
    burst = QoSProfile(depth=10, history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
    kp_pub = node.create_publisher(Keypoints, "/kp", burst)
    js_pub = node.create_publisher(JointState, "/js", latched)
    out = tmp_path / f"bag_{storage}"
    proc = subprocess.Popen(cli_command("bag", "record", "-o", str(out), "-s", storage, "/kp", "/js"),
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert spin_until(lambda: kp_pub.get_subscription_count() > 0 and js_pub.get_subscription_count() > 0,
                          30.0), "recorder did not subscribe"
        kps, joints = _messages()
        for i, m in enumerate(kps):
            kp_pub.publish(m)
            if i % 5 == 0:
                js_pub.publish(joints[i // 5])
        assert kp_pub.wait_for_all_acked(Duration(seconds=10)) and js_pub.wait_for_all_acked(Duration(seconds=10))
    finally:
        proc.send_signal(signal.SIGINT)
        _out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    return out, kps, joints


@pytest.mark.slow
@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_record_sigint_loses_nothing_and_play_reproduces(tmp_path, make_node, spin_until, ros_subprocess_env,
                                                         storage, capsys):
    bag, kps, joints = _record(tmp_path, make_node, spin_until, ros_subprocess_env, storage)

    # Readable by the rosbags library without our code; every message published before SIGINT is there.
    reader = Reader(bag)
    reader.open()
    counts = {c.topic: c.msgcount for c in reader.connections}
    types = {c.topic: c.msgtype for c in reader.connections}
    recorded = [deserialize_message(bytes(d), Keypoints)
                for c, _t, d in reader.messages() if c.topic == "/kp"]
    reader.close()
    assert counts == {"/kp": N_KEYPOINTS, "/js": N_JOINTS}
    assert types == {"/kp": "visirl_msgs/msg/Keypoints", "/js": "sensor_msgs/msg/JointState"}
    assert recorded == kps

    from visirl_bringup.cli import main

    capsys.readouterr()
    assert main(["bag", "info", str(bag)]) == 0  # in process: the bag's reading is what is checked here
    info = capsys.readouterr().out
    assert f"Messages:          {N_KEYPOINTS + N_JOINTS}" in info
    assert f"Topic: /kp | Type: visirl_msgs/msg/Keypoints | Count: {N_KEYPOINTS}" in info

    # Play it back to a subscriber here: the same messages, in order (compared after deserialisation).
    node = make_node("bag_sink")
    got_kp, got_js = [], []
    node.create_subscription(Keypoints, "/kp", got_kp.append, QoSProfile(depth=1000))
    node.create_subscription(JointState, "/js", got_js.append, QoSProfile(depth=1000))
    proc = subprocess.Popen(cli_command("bag", "play", str(bag), "--rate", "4", "--wait-for-subscribers", "20"),
                            env=ros_subprocess_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert spin_until(lambda: len(got_kp) == N_KEYPOINTS and len(got_js) == N_JOINTS and proc.poll() is not None,
                      60.0), (len(got_kp), len(got_js), proc.poll(),
                              "first stamps received", [m.header.stamp.sec for m in got_kp[:3]],
                              "last", [m.header.stamp.sec for m in got_kp[-3:]])
    assert proc.returncode == 0, proc.stderr.read()
    assert got_kp == kps
    assert [list(m.position) for m in got_js] == [list(m.position) for m in joints]


def test_truncated_bag_is_one_line_error(tmp_path, capsys):
    """A bag cut short (a full disk, a copy interrupted): info and play name it in one line, no traceback."""
    from rclpy.serialization import serialize_message

    from visirl_bringup.cli import main
    from visirl_ros.bag import BagWriter

    broken = tmp_path / "broken"
    kps, _joints = _messages()
    with BagWriter(broken) as w:  # the recorder's writer (bag record's process is tested above)
        w.add_topic("/kp", "visirl_msgs/msg/Keypoints")
        for i, m in enumerate(kps):
            w.write("/kp", 1_000_000_000 + i * 10_000_000, serialize_message(m))
    (mcap_file,) = broken.glob("*.mcap")
    mcap_file.write_bytes(mcap_file.read_bytes()[: mcap_file.stat().st_size * 2 // 3])
    for verb in ("info", "play"):
        assert main(["bag", verb, str(broken)]) != 0
        err = capsys.readouterr().err.strip()
        assert str(broken) in err and "Traceback" not in err and len(err.splitlines()) == 1, err


def test_record_refuses_existing_output(tmp_path, ros_subprocess_env):
    (tmp_path / "exists").mkdir()
    res = subprocess.run(cli_command("bag", "record", "-o", str(tmp_path / "exists"), "-a"),
                         env=ros_subprocess_env, capture_output=True, text=True, timeout=60)
    assert res.returncode != 0 and "already exists" in res.stderr and "Traceback" not in res.stderr
