"""sim_node in-process: images and joint states on the wire, commands move the arm, reset, bad input."""

import numpy as np
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Float64MultiArray

from visirl_msgs.msg import EpisodeStatus, PrivilegedState
from visirl_msgs.srv import ResetEpisode
from visirl_description.panda import COMMAND_UPPER, JOINT_NAMES
from visirl_sim.sim_node import SimNode
from visirl_ros.convert import image_msg_to_rgb, stamp_to_ns


def _sim(make_node, mode="fast", **params):
    overrides = [Parameter("mode", value=mode)] + [Parameter(k, value=v) for k, v in params.items()]
    return make_node(cls=SimNode, parameter_overrides=overrides)


def _collect(make_node, *topics):
    node = make_node("probe")
    got = {t: [] for t, _ in topics}
    for topic, cls in topics:
        node.create_subscription(cls, topic, got[topic].append, 100)
    return node, got


def test_images_and_joint_states_arrive_with_encoding_size_and_stamps(make_node, spin_until):
    _sim(make_node, image_size=64)
    _, got = _collect(make_node, ("/camera/image_raw", Image), ("/joint_states", JointState))
    assert spin_until(lambda: len(got["/camera/image_raw"]) >= 5 and len(got["/joint_states"]) >= 5)
    img = got["/camera/image_raw"][-1]
    assert (img.encoding, img.width, img.height, img.step) == ("rgb8", 64, 64, 192)
    assert image_msg_to_rgb(img).shape == (64, 64, 3)
    js = got["/joint_states"][-1]
    assert list(js.name) == JOINT_NAMES and len(js.position) == len(js.velocity) == len(js.effort) == 9
    image_stamps = [stamp_to_ns(m.header.stamp) for m in got["/camera/image_raw"]]
    joint_stamps = {stamp_to_ns(m.header.stamp) for m in got["/joint_states"]}
    assert set(image_stamps[:3]) <= joint_stamps  # image and joint state of a step share the stamp
    periods = np.diff(image_stamps)
    assert np.all(periods == 1_000_000_000 // 30), periods[:5]  # sim time, 30 Hz


def test_command_moves_the_arm(make_node, spin_until):
    _sim(make_node)
    probe, got = _collect(make_node, ("/joint_states", JointState))
    pub = probe.create_publisher(Float64MultiArray, "/joint_commands", 10)
    assert spin_until(lambda: got["/joint_states"])
    start = np.array(got["/joint_states"][-1].position)
    target = np.concatenate([start[:7], [0.04]])
    target[0] += 0.3
    pub.publish(Float64MultiArray(data=target.tolist()))
    assert spin_until(lambda: abs(got["/joint_states"][-1].position[0] - target[0]) < 0.01, 10.0)


def test_reset_service(make_node, spin_until):
    sim = _sim(make_node)
    probe, got = _collect(make_node, ("/visirl/episode", EpisodeStatus), ("/visirl/privileged", PrivilegedState))
    client = probe.create_client(ResetEpisode, "/sim/reset")
    assert spin_until(client.service_is_ready)
    future = client.call_async(ResetEpisode.Request(seed=5))
    assert spin_until(future.done)
    res = future.result()
    assert res.success and res.seed == 5 and res.episode == 1
    assert spin_until(lambda: any(s.seed == 5 for s in got["/visirl/episode"]))
    first = next(s for s in got["/visirl/episode"] if s.seed == 5)
    assert first.step == 0 and first.episode == 1 and not first.done
    x, y, _ = sim.env.sample_small_cube(np.random.default_rng(5))
    assert spin_until(lambda: any(p.header.stamp == first.header.stamp for p in got["/visirl/privileged"]))
    priv = next(p for p in got["/visirl/privileged"] if p.header.stamp == first.header.stamp)
    assert abs(priv.poses[0].position.x - x) < 1e-6 and abs(priv.poses[0].position.y - y) < 1e-6
    future = client.call_async(ResetEpisode.Request(seed=-1))  # next seed
    assert spin_until(future.done) and future.result().seed == 6


def test_bad_commands_are_dropped_or_clamped_and_the_sim_keeps_running(make_node, spin_until):
    sim = _sim(make_node)
    probe, got = _collect(make_node, ("/joint_states", JointState))
    pub = probe.create_publisher(Float64MultiArray, "/joint_commands", 10)
    assert spin_until(lambda: pub.get_subscription_count() > 0 and got["/joint_states"])
    before = sim.env.last_command
    for data in ([0.1] * 3, [float("nan")] * 8, [float("inf")] * 9):
        pub.publish(Float64MultiArray(data=data))
    assert spin_until(lambda: sim.bad.counts.get("length", 0) == 1 and sim.bad.counts.get("nan", 0) == 2)
    steps = sim.total_steps  # all three handled; a command they had left pending is applied by the next step
    assert spin_until(lambda: sim.total_steps >= steps + 2)
    np.testing.assert_array_equal(sim.env.last_command, before)  # nothing applied
    pub.publish(Float64MultiArray(data=[100.0] * 8))
    assert spin_until(lambda: sim.bad.counts.get("clamped", 0) == 1)
    assert spin_until(lambda: np.array_equal(sim.env.last_command, np.minimum(100.0, COMMAND_UPPER)))
    n = len(got["/joint_states"])
    assert spin_until(lambda: len(got["/joint_states"]) > n + 10)  # still running


def test_lockstep_steps_once_per_command(make_node, spin_until):
    sim = _sim(make_node, mode="lockstep", lockstep_timeout=0.0, lockstep_wait_subscribers=0)
    probe, got = _collect(make_node, ("/visirl/episode", EpisodeStatus))
    pub = probe.create_publisher(Float64MultiArray, "/joint_commands", 10)
    client = probe.create_client(ResetEpisode, "/sim/reset")
    assert spin_until(lambda: client.service_is_ready() and pub.get_subscription_count() > 0
                      and sim.pub_episode.get_subscription_count() > 0)
    # lockstep: nothing before the first reset, not even for a command. Wait until the sim has handled that
    # command (or published something), then reset: the sim's messages arrive in order, so anything it had
    # published before the reset would come before the reset's step 0.
    pub.publish(Float64MultiArray(data=sim.env.last_command.tolist()))
    assert spin_until(lambda: sim.bad.counts.get("not_started") or got["/visirl/episode"])
    assert got["/visirl/episode"] == [] and sim.bad.counts.get("not_started") == 1
    future = client.call_async(ResetEpisode.Request(seed=1))
    assert spin_until(lambda: future.done() and got["/visirl/episode"])
    assert [(s.seed, s.step) for s in got["/visirl/episode"]] == [(1, 0)]
    for k in range(3):
        pub.publish(Float64MultiArray(data=sim.env.last_command.tolist()))
        assert spin_until(lambda: len(got["/visirl/episode"]) >= k + 2)
    # Once per command: a second step from any of them would come before the next reset's step 0.
    future = client.call_async(ResetEpisode.Request(seed=2))
    assert spin_until(lambda: future.done() and got["/visirl/episode"][-1].seed == 2)
    assert [(s.seed, s.step) for s in got["/visirl/episode"]] == [(1, 0), (1, 1), (1, 2), (1, 3), (2, 0)]


def test_invalid_parameter_is_a_clear_error(make_node):
    import pytest

    with pytest.raises(ValueError, match="mode must be one of"):
        _sim(make_node, mode="warp")
    with pytest.raises(ValueError, match="image_size"):
        _sim(make_node, image_size=3)


def test_runtime_parameter_change_refused_and_sim_keeps_running(make_node, spin_until):
    sim = _sim(make_node)
    _, got = _collect(make_node, ("/joint_states", JointState))
    results = sim.set_parameters([Parameter("image_size", value=96)])
    assert not results[0].successful and "start-up" in results[0].reason
    assert sim.config.image_size == 64
    assert spin_until(lambda: len(got["/joint_states"]) > 5)


def test_unknown_parameter_override_is_reported(make_node):
    from visirl_ros.params import warn_unknown_overrides

    sim = _sim(make_node, image_sise=96)
    assert warn_unknown_overrides(sim) == ["image_sise"]


def test_depth_image_and_calibration_put_the_cubes_pixel_on_the_cubes_surface(make_node, spin_until):
    """With render_depth: a 32FC1 depth image per step (registered to the colour image), CameraInfo and the
    camera's optical frame on /tf_static. The published calibration alone lifts the small cube's pixel, with the
    depth there, onto the cube's surface (its centre seen from the camera: half an edge in front of it)."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from scipy.spatial.transform import Rotation
    from sensor_msgs.msg import CameraInfo
    from tf2_msgs.msg import TFMessage

    from visirl_description.cameras import PinholeCamera
    from visirl_ros.convert import depth_msg_to_array
    from visirl_ros.transforms import StaticTransforms

    _sim(make_node, render_depth=True, image_size=96)
    probe, got = _collect(make_node, ("/camera/depth/image_raw", Image), ("/visirl/privileged", PrivilegedState))
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    calib: dict = {}
    probe.create_subscription(CameraInfo, "/camera/camera_info", lambda m: calib.update(info=m), latched)
    probe.create_subscription(TFMessage, "/tf_static", lambda m: calib.update(tf=m), latched)
    def pair():  # a depth image and the privileged state of the same step (they arrive on their own topics)
        stamps = {(p.header.stamp.sec, p.header.stamp.nanosec): p for p in got["/visirl/privileged"]}
        return next(((d, stamps[(d.header.stamp.sec, d.header.stamp.nanosec)])
                     for d in reversed(got["/camera/depth/image_raw"])
                     if (d.header.stamp.sec, d.header.stamp.nanosec) in stamps), None)

    assert spin_until(lambda: pair() is not None and len(calib) == 2)
    d, priv = pair()
    assert d.encoding == "32FC1" and d.header.frame_id == calib["info"].header.frame_id == "camera"
    tf = StaticTransforms()
    tf.add(calib["tf"].transforms)
    camera = PinholeCamera(np.asarray(calib["info"].k).reshape(3, 3), tf.lookup("panda_link0", "camera"))
    depth = depth_msg_to_array(d)
    col, row = int(priv.pixel_u[0]), int(priv.pixel_v[0])  # the pixel under the cube's centre
    point = camera.backproject(np.array([col + 0.5, row + 0.5]), depth[row, col])  # its centre's ray
    cube = priv.poses[0]
    centre = np.array([cube.position.x, cube.position.y, cube.position.z])
    rot = Rotation.from_quat([cube.orientation.x, cube.orientation.y, cube.orientation.z, cube.orientation.w])
    local = rot.inv().apply(point - centre)  # in the cube's frame: on a face, |coordinate| = half the edge
    assert abs(np.abs(local).max() - 0.025) < 0.004, local
    assert np.linalg.norm(tf.lookup("world", "panda_link0") - np.eye(4)) < 1e-12


def test_lockstep_stop_at_done_ignores_commands_until_the_reset(make_node, spin_until):
    sim = _sim(make_node, mode="lockstep", lockstep_timeout=0.0, lockstep_wait_subscribers=0, max_steps=2,
               lockstep_stop_at_done=True)
    probe, got = _collect(make_node, ("/visirl/episode", EpisodeStatus))
    pub = probe.create_publisher(Float64MultiArray, "/joint_commands", 10)
    client = probe.create_client(ResetEpisode, "/sim/reset")
    assert spin_until(lambda: client.service_is_ready() and pub.get_subscription_count() > 0
                      and sim.pub_episode.get_subscription_count() > 0)
    future = client.call_async(ResetEpisode.Request(seed=1))
    assert spin_until(lambda: future.done() and got["/visirl/episode"])
    for k in range(4):  # the episode ends at step 2 (max_steps); the later commands step nothing
        pub.publish(Float64MultiArray(data=sim.env.last_command.tolist()))
        # handled: it stepped (a message came) or it was refused (counted)
        assert spin_until(lambda: len(got["/visirl/episode"]) - 1 + sim.bad.counts.get("after_done", 0) >= k + 1)
    assert sim.bad.counts.get("after_done") == 2  # counted, logged once
    # A step from a refused command would arrive before the reset's step 0 (the sim's messages come in order).
    future = client.call_async(ResetEpisode.Request(seed=2))
    assert spin_until(lambda: future.done() and got["/visirl/episode"][-1].seed == 2)
    assert [(s.seed, s.step, s.done) for s in got["/visirl/episode"]] == [(1, 0, False), (1, 1, False),
                                                                          (1, 2, True), (2, 0, False)]
