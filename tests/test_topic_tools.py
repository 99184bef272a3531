"""topic list/info/echo/hz/pub between processes: these pass only when messages really flow."""

import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import yaml
from std_msgs.msg import String
from visirl_msgs.msg import Keypoints

from visirl_ros.convert import keypoints_to_msg
from visirl_testing.processes import cli_command

ROOT = Path(__file__).resolve().parents[1]


def _publish_keypoints(make_node, topic="/test_keypoints"):
    node = make_node("kp_pub")
    pub = node.create_publisher(Keypoints, topic, 10)
    msg = keypoints_to_msg(np.array([[1.5, 2.5, 0.25], [10.0, 20.0, 1.0]]), 64, 48)
    msg.header.frame_id = "camera"
    return node, pub, msg


def _spin_while_running(spin_until, proc, publish=None, timeout=20.0, period=0.05):
    """Spin (publishing now and then) until the child process exits; returns its stdout, stderr."""
    last = [0.0]

    def done():
        if publish is not None and time.monotonic() - last[0] > period:
            publish()
            last[0] = time.monotonic()
        return proc.poll() is not None

    assert spin_until(done, timeout), "child process did not finish"
    return proc.communicate(timeout=5)


def test_echo_once_receives_a_keypoints_message_from_another_process(make_node, spin_until, ros_subprocess_env):
    node, pub, msg = _publish_keypoints(make_node)
    proc = subprocess.Popen(cli_command("topic", "echo", "/test_keypoints", "--once"), env=ros_subprocess_env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = _spin_while_running(spin_until, proc, publish=lambda: pub.publish(msg))
    assert proc.returncode == 0, err
    doc = yaml.safe_load(out.split("---")[0])
    assert doc["width"] == 64 and doc["height"] == 48 and doc["header"]["frame_id"] == "camera"
    assert doc["x"] == [1.5, 10.0] and doc["y"] == [2.5, 20.0] and doc["intensity"] == [0.25, 1.0]


def test_echo_field(make_node, spin_until, ros_subprocess_env):
    node, pub, msg = _publish_keypoints(make_node)
    proc = subprocess.Popen(cli_command("topic", "echo", "/test_keypoints", "--once", "--field", "x"),
                            env=ros_subprocess_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = _spin_while_running(spin_until, proc, publish=lambda: pub.publish(msg))
    assert yaml.safe_load(out.split("---")[0]) == [1.5, 10.0], err


def test_list_and_info(make_node, spin_until, ros_subprocess_env):
    node, pub, msg = _publish_keypoints(make_node)
    node.create_subscription(String, "/test_chatter", lambda m: None, 10)
    proc = subprocess.Popen(cli_command("topic", "list", "-t"), env=ros_subprocess_env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = _spin_while_running(spin_until, proc)
    assert "/test_keypoints [visirl_msgs/msg/Keypoints]" in out.splitlines(), out + err
    assert "/test_chatter [std_msgs/msg/String]" in out.splitlines()
    proc = subprocess.Popen(cli_command("topic", "info", "/test_keypoints", "-v"), env=ros_subprocess_env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = _spin_while_running(spin_until, proc)
    assert "Type: visirl_msgs/msg/Keypoints" in out and "Publisher count: 1" in out, out + err
    assert "Node name: kp_pub" in out


def test_pub_once_reaches_a_subscriber(make_node, spin_until, ros_subprocess_env):
    node = make_node("listener")
    got = []
    node.create_subscription(Keypoints, "/test_pub", got.append, 10)
    proc = subprocess.Popen(cli_command("topic", "pub", "/test_pub", "visirl_msgs/msg/Keypoints",
                                        "{header: auto, width: 32, x: [1.0, 2.0], y: [3.0, 4.0], intensity: [0.5, 1]}",
                                        "--once"),
                            env=ros_subprocess_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert spin_until(lambda: got, 20.0), proc.stderr.read() if proc.poll() is not None else "no message"
    proc.wait(timeout=10)
    assert proc.returncode == 0
    assert got[0].width == 32 and list(got[0].x) == [1.0, 2.0] and list(got[0].intensity) == [0.5, 1.0]
    assert got[0].header.stamp.sec > 1_600_000_000  # 'auto' stamped it now


def test_run_and_hz_of_a_30hz_node(ros_subprocess_env, make_node, spin_until):
    """`./visirl run` starts a node; `topic hz` gives the rate this test measures itself from the messages'
    stamps over the same seconds (within 10 %: a busy machine may slow the node, not the agreement); SIGINT
    stops the node cleanly."""
    node = subprocess.Popen([str(ROOT / "visirl"), "run", "visirl_perception", "synthetic_keypoints",
                             "--ros-args", "-p", "rate_hz:=30.0"],
                            env=ros_subprocess_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        watch = make_node("hz_watch")
        stamps: list[float] = []
        watch.create_subscription(Keypoints, "/keypoints",
                                  lambda m: stamps.append(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec), 100)
        assert spin_until(lambda: len(stamps) > 0, timeout=60), "the node published nothing"
        hz = subprocess.Popen(cli_command("topic", "hz", "/keypoints", "--duration", "4", "--spin-time", "10"),
                              env=ros_subprocess_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        stamps.clear()
        spin_until(lambda: hz.poll() is not None, timeout=60)
        out, err = hz.communicate(timeout=10)
        assert hz.returncode == 0, err
        last = out.strip().splitlines()[-2:]
        rate = float(last[0].split(":")[1])
        ours = (len(stamps) - 1) / (stamps[-1] - stamps[0])
        assert ours > 10.0, ours  # the node did publish at a rate (30 Hz asked)
        assert abs(rate - ours) <= 0.1 * ours, (rate, ours, out)
        assert "min:" in last[1] and "std dev:" in last[1]
    finally:
        node.send_signal(signal.SIGINT)
        try:
            out, err = node.communicate(timeout=30)
        finally:
            node.kill()  # never left running, whatever failed above
    assert node.returncode == 0, err
    assert "Traceback" not in err
