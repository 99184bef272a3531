"""Bad input as a suite: every topic each node subscribes to gets malformed messages of every kind, at a high rate.

The nodes (sim_node, expert_node, keypoint_node, mpc_node, foxglove_bridge) run in this process, so a callback
that raised would fail the test at once. Checked: no node dies, each kind of problem is logged once per node (then
counted), no command outside the joint limits is published, and the graph still works afterwards. The suite
prints how many cases it tried.
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict

import numpy as np
import pytest
import torch
from geometry_msgs.msg import Pose
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Float64MultiArray, String

from visirl_msgs.msg import EpisodeStatus, Keypoints, PlanStatus, PrivilegedState
from visirl_description.panda import COMMAND_LOWER, COMMAND_UPPER, JOINT_NAMES
from visirl_ros.convert import arrays_to_joint_state, keypoints_to_msg, rgb_to_image_msg
from visirl_testing.foxglove_client import FoxgloveClient
from visirl_testing.processes import wait_for

K = 6
RATE_REPEATS = 20  # each case is published this many times back to back
RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
HOME = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785, 0.04, 0.04])


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    from visirl_dynamics.config import DynamicsConfig
    from visirl_dynamics.model import DynamicsModel
    from visirl_dynamics.train import CHECKPOINT_KIND as DYN
    from visirl_perception.keypoint_net import KeypointConfig, Transporter
    from visirl_perception.train import CHECKPOINT_KIND as KP
    from visirl_planner.goals import save_goal
    from visirl_compute.checkpoint import save_checkpoint

    d = tmp_path_factory.mktemp("fuzz")
    torch.manual_seed(0)
    kcfg = KeypointConfig(num_keypoints=K, image_size=64)
    save_checkpoint(d / "kp.safetensors", KP, Transporter(kcfg), {"model": asdict(kcfg), "train": {}}, 0)
    model = DynamicsModel(DynamicsConfig(num_keypoints=K, hidden=16, ensemble=2))
    save_checkpoint(d / "dyn.safetensors", DYN, model, {"model": asdict(model.cfg), "train": {}}, 0)
    save_goal(d / "goal.npz", np.tile(np.array([[40.0, 20.0, 1.0]]), (6, K, 1)), 64)
    return d


def _image(h=64, w=64, **fields) -> Image:
    msg = rgb_to_image_msg(np.full((h, w, 3), 90, np.uint8))
    for k, v in fields.items():
        setattr(msg, k, v)
    return msg


def _stamped(msg, sec: int):
    msg.header.stamp.sec = sec
    return msg


def _kp(**fields) -> Keypoints:
    msg = keypoints_to_msg(np.tile(np.array([[30.0, 30.0, 0.8]]), (K, 1)), 64, 64)
    for k, v in fields.items():
        setattr(msg, k, v)
    return msg


def _js(position=None, names=None, velocity=None) -> JointState:
    msg = arrays_to_joint_state(JOINT_NAMES, HOME)
    if names is not None:
        msg.name = names
    if position is not None:
        msg.position = position
    if velocity is not None:
        msg.velocity = velocity
    return msg


def _priv(names, poses) -> PrivilegedState:
    msg = PrivilegedState(names=names, poses=poses)
    return msg


def _nan_pose() -> Pose:
    p = Pose()
    p.position.x = math.nan
    return p


def cases() -> dict[tuple[str, type], list]:
    """(topic, type) -> malformed messages of every kind."""
    bad_images = [
        _image(encoding="bogus"), _image(encoding="16UC1"), _image(32, 32), _image(data=bytes(100)),
        _image(0, 0), _image(step=10), _image(width=100000, height=100000), _stamped(_image(), 2_000_000_000),
        _stamped(_image(), 0), _image(), ]
    bad_images[-1].header.frame_id = "no_such_frame"
    n = float("nan")
    return {
        ("/camera/image_raw", Image): bad_images,
        ("/wrist_camera/image_raw", Image): bad_images,
        ("/keypoints", Keypoints): [
            _kp(x=[n] * K), _kp(intensity=[math.inf] * K), _kp(x=[], y=[], intensity=[]), _kp(x=[1.0] * (K - 1)),
            keypoints_to_msg(np.ones((K + 3, 3)), 64, 64), _kp(x=[1e9] * K, intensity=[-5.0] * K),
            _kp(width=0, height=0), _stamped(_kp(), 2_000_000_000), _stamped(_kp(), 0)],
        ("/joint_states", JointState): [
            _js(position=[n] * 9), JointState(), _js(names=[f"nope{i}" for i in range(9)]), _js(position=[0.0] * 4),
            _js(position=[100.0] * 9), _js(velocity=[math.inf] * 9), _stamped(_js(), 2_000_000_000)],
        ("/visirl/episode", EpisodeStatus): [
            EpisodeStatus(episode=999999, step=4_000_000_000, done=True, success=True),
            _stamped(EpisodeStatus(episode=0, step=0), 0), EpisodeStatus(episode=7, phase="x" * 5000)],
        ("/visirl/privileged", PrivilegedState): [
            _priv(["small_cube", "big_cube", "gripper"], [Pose()]), _priv(["small_cube"], [_nan_pose()]),
            _priv([], []), _priv(["who"] * 3, [Pose()] * 3)],
        ("/mpc/plan", PlanStatus): [PlanStatus(mode="plan", plan_ms=math.nan, command=[]),
                                     PlanStatus(mode="?" * 1000, command=[math.inf] * 3)],
        ("/visirl/expert_phase", String): [String(data=""), String(data="x" * 100000), String(data="done")],
    }


COMMAND_CASES = [[], [math.nan] * 8, [math.inf] * 8, [0.0] * 3, [0.0] * 20, [1e6] * 8, [-1e6] * 9]


def test_every_subscriber_survives_malformed_input_and_the_graph_still_works(models, make_node, spin_until,
                                                                           spin_for, capfd):
    from visirl_planner.mpc_node import MpcNode
    from visirl_perception.keypoint_node import KeypointNode
    from visirl_sim.expert_node import ExpertNode
    from visirl_sim.sim_node import SimNode
    from visirl_ros2cli.foxglove_bridge import FoxgloveBridge

    sim = make_node(cls=SimNode, parameter_overrides=[Parameter("mode", value="fast"),
                                                      Parameter("image_size", value=64)])
    expert = make_node(cls=ExpertNode)
    kp_node = make_node(cls=KeypointNode, parameter_overrides=[Parameter("checkpoint", value=str(models / "kp.safetensors"))])
    mpc = make_node(cls=MpcNode, parameter_overrides=[
        Parameter("dynamics", value=str(models / "dyn.safetensors")), Parameter("goal", value=str(models / "goal.npz")),
        Parameter("goal_mode", value="absolute"), Parameter("iterations", value=2), Parameter("stale_after", value=1.0),
        Parameter("track", value=True), Parameter("wrist_position", value=True)])
    fox = make_node(cls=FoxgloveBridge, parameter_overrides=[Parameter("port", value=0)])
    client = FoxgloveClient(fox.port)  # a viewer on every channel, so the bridge converts (and checks) everything
    assert wait_for(lambda: len(client.channels) >= 8)
    for i, topic in enumerate(sorted(client.channels)):
        client.subscribe(i + 1, topic)
    nodes = {"sim_node": sim, "expert_node": expert, "keypoint_node": kp_node, "mpc_node": mpc, "foxglove_bridge": fox}
    probe = make_node("fuzz_probe")
    commands: list[np.ndarray] = []
    probe.create_subscription(Float64MultiArray, "/joint_commands", lambda m: commands.append(np.array(m.data)), 1000)
    kps: list = []
    probe.create_subscription(Keypoints, "/keypoints", kps.append, 100)
    joints: list = []
    probe.create_subscription(JointState, "/joint_states", joints.append, 100)
    pubs = {}
    for (topic, cls) in cases():
        qos = qos_profile_sensor_data if topic == "/camera/image_raw" else RELIABLE
        pubs[topic] = probe.create_publisher(cls, topic, qos)
    assert spin_until(lambda: all(p.get_subscription_count() > 0 for t, p in pubs.items() if t != "/mpc/plan")
                      and len(joints) > 5 and len(kps) > 3, timeout=30)
    tried = 0
    for (topic, _cls), msgs in cases().items():
        for msg in msgs:
            for _ in range(RATE_REPEATS):
                pubs[topic].publish(msg)
                tried += 1
            spin_for(0.05)  # pacing: every node takes them
    # Every command a node published so far was within the joint limits (ours come next, in their own phase).
    assert commands, "no node published a command"
    own = np.array([np.all(c >= COMMAND_LOWER - 1e-9) and np.all(c <= COMMAND_UPPER + 1e-9) for c in commands
                    if len(c) == 8])
    assert own.all(), "a command outside the joint limits was published"
    cmd_pub = probe.create_publisher(Float64MultiArray, "/joint_commands", RELIABLE)
    for data in COMMAND_CASES:
        for _ in range(RATE_REPEATS):
            cmd_pub.publish(Float64MultiArray(data=data))
            tried += 1
        spin_for(0.05)  # pacing
    # The graph still works: the simulator steps, the detector answers a good image, the planner plans.
    n_js, n_kp, n_plans = len(joints), len(kps), mpc.plans
    assert spin_until(lambda: len(joints) > n_js + 10 and len(kps) > n_kp + 5, timeout=30)
    assert spin_until(lambda: mpc.plans > n_plans, timeout=30), "the planner stopped planning"
    assert np.all(np.isfinite(sim.obs.joint_position))
    # Each kind of problem was logged once per node, then counted.
    err = capfd.readouterr().err
    logged = re.findall(r"\[(\w+)\]: .*\(further '([\w-]+)' problems are counted, not logged\)", err)
    assert len(logged) == len(set(logged)), "a kind of problem was logged twice by one node"
    counted = {name: dict(node.bad.counts) for name, node in nodes.items() if hasattr(node, "bad")}
    for name in ("sim_node", "keypoint_node", "mpc_node", "foxglove_bridge"):
        assert counted[name], f"{name} dropped nothing: {counted}"
        for kind, n in counted[name].items():
            assert (name, kind) in logged, f"{name}: '{kind}' was counted ({n}) but never logged"
    client.close()
    print(f"\nbad-input suite: {tried} malformed messages ({sum(len(v) for v in cases().values()) + len(COMMAND_CASES)} "
          f"kinds x {RATE_REPEATS}) on {len(cases()) + 1} topics into {len(nodes)} nodes; dropped and counted: "
          f"{ {n: sum(c.values()) for n, c in counted.items()} }")
