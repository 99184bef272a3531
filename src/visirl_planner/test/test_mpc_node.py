"""mpc_node in-process: keypoints + joint states in, commands within limits out; stale -> hold; bad input dropped."""

from dataclasses import asdict

import numpy as np
import pytest
import torch
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from visirl_dynamics.config import DynamicsConfig
from visirl_dynamics.model import DynamicsModel
from visirl_dynamics.train import CHECKPOINT_KIND
from visirl_msgs.msg import Keypoints
from visirl_planner.goals import save_goal
from visirl_planner.mpc_node import MpcNode
from visirl_sim.robot import COMMAND_LOWER, COMMAND_UPPER, JOINT_NAMES
from visirl_tools.checkpoint import save_checkpoint
from visirl_tools.convert import arrays_to_joint_state, keypoints_to_msg

K = 5
HOME = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785, 0.04, 0.04])


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("mpc")
    torch.manual_seed(0)
    model = DynamicsModel(DynamicsConfig(num_keypoints=K, hidden=16, ensemble=2))
    save_checkpoint(d / "dyn.safetensors", CHECKPOINT_KIND, model, {"model": asdict(model.cfg), "train": {}}, 0)
    goal = np.tile(np.array([[30.0, 20.0, 1.0]]), (6, K, 1))
    goal[:, :, 0] += np.arange(6)[:, None]
    save_goal(d / "goal.npz", goal, 64)
    return d


def _node(make_node, files, **extra):
    params = [Parameter("dynamics", value=str(files / "dyn.safetensors")),
              Parameter("goal", value=str(files / "goal.npz")), Parameter("iterations", value=3),
              Parameter("rate_hz", value=20.0), Parameter("stale_after", value=0.3)]
    params += [Parameter(k, value=v) for k, v in extra.items()]
    return make_node(cls=MpcNode, parameter_overrides=params)


def _io(make_node):
    probe = make_node("probe")
    got: list[np.ndarray] = []
    probe.create_subscription(Float64MultiArray, "/joint_commands", lambda m: got.append(np.array(m.data)), 10)
    pub_kp = probe.create_publisher(Keypoints, "/keypoints", 10)
    pub_q = probe.create_publisher(JointState, "/joint_states", 10)
    return got, pub_kp, pub_q


def _send(pub_kp, pub_q, kp=None, q=HOME):
    pub_kp.publish(keypoints_to_msg(np.full((K, 3), 32.0) if kp is None else kp, 64, 64))
    pub_q.publish(arrays_to_joint_state(JOINT_NAMES, q))


def test_plans_from_fresh_input_within_limits_then_holds_when_stale(make_node, spin_until, files):
    node = _node(make_node, files)
    got, pub_kp, pub_q = _io(make_node)
    assert spin_until(lambda: pub_kp.get_subscription_count() > 0 and pub_q.get_subscription_count() > 0)
    assert spin_until(lambda: _send(pub_kp, pub_q) or node.plans >= 3)
    cmds = np.array(got)
    assert cmds.shape[1] == 8 and np.all(cmds >= COMMAND_LOWER - 1e-9) and np.all(cmds <= COMMAND_UPPER + 1e-9)
    # Joints at their upper limits: commands are clamped to them.
    top = np.concatenate([COMMAND_UPPER[:7], [0.04, 0.04]])
    n = len(got)
    assert spin_until(lambda: _send(pub_kp, pub_q, q=top) or len(got) > n + 3)
    assert np.all(np.array(got[n:]) <= COMMAND_UPPER + 1e-9)
    # Input stops: the watchdog holds the last measured joints and stops planning.
    assert spin_until(lambda: node.holding, timeout=5.0)
    plans, n = node.plans, len(got)
    assert spin_until(lambda: len(got) >= n + 3)
    np.testing.assert_allclose(got[-1], np.concatenate([top[:7], [top[7]]]))
    assert node.plans == plans
    # Data flows again: planning resumes.
    assert spin_until(lambda: _send(pub_kp, pub_q) or (not node.holding and node.plans > plans))


def test_bad_input_is_dropped_and_logged_once_and_no_motion_comes_from_it(make_node, spin_until, files):
    node = _node(make_node, files)
    got, pub_kp, pub_q = _io(make_node)
    assert spin_until(lambda: pub_kp.get_subscription_count() > 0 and pub_q.get_subscription_count() > 0)
    nan_kp = np.full((K, 3), 32.0)
    nan_kp[0, 0] = np.nan
    bad_q = HOME.copy()
    bad_q[2] = np.inf
    cases = [
        (lambda: pub_kp.publish(keypoints_to_msg(nan_kp, 64, 64)), "nan"),
        (lambda: pub_kp.publish(keypoints_to_msg(np.full((K + 2, 3), 32.0), 64, 64)), "count"),
        (lambda: pub_q.publish(arrays_to_joint_state(JOINT_NAMES, bad_q)), "nan"),
        (lambda: pub_q.publish(arrays_to_joint_state(JOINT_NAMES[:5], HOME[:5])), "names"),
    ]
    for send, kind in cases:
        assert spin_until(lambda send=send, kind=kind: send() or node.bad.counts.get(kind, 0) >= 1), kind
    assert node.plans == 0 and node.keypoints is None and not node.joints
    assert spin_until(lambda: _send(pub_kp, pub_q) or node.plans >= 1)  # and it still works


def test_missing_files_and_bad_parameters_are_clear_errors(make_node, files, tmp_path):
    with pytest.raises(ValueError, match="nope.safetensors"):
        _node(make_node, files, dynamics=str(tmp_path / "nope.safetensors"))
    with pytest.raises(ValueError, match="nope.npz"):
        _node(make_node, files, goal=str(tmp_path / "nope.npz"))
    save_goal(tmp_path / "k3.npz", np.zeros((2, 3, 3)), 64)
    with pytest.raises(ValueError, match="K=3"):
        _node(make_node, files, goal=str(tmp_path / "k3.npz"))
    with pytest.raises(ValueError, match="planner"):
        _node(make_node, files, planner="random")
    with pytest.raises(ValueError, match="unknown cost"):
        _node(make_node, files, cost="nope")


def test_the_params_file_names_only_declared_parameters():
    """config/planner.yaml stays in step with the nodes' parameters."""
    from pathlib import Path

    import yaml

    from visirl_planner.config import IrlConfig, MpcConfig

    data = yaml.safe_load((Path(__file__).resolve().parents[1] / "config" / "planner.yaml").read_text())
    mpc_extra = {"dynamics", "cost", "cost_checkpoint", "goal", "goal_mode", "rate_hz", "stale_after", "threads"}
    trainer_extra = {"demos", "held_out", "keypoints", "dynamics", "output", "exit_when_done"}
    assert set(data["mpc_node"]["ros__parameters"]) <= set(MpcConfig.__dataclass_fields__) | mpc_extra
    assert set(data["trainer_node"]["ros__parameters"]) <= set(IrlConfig.__dataclass_fields__) | trainer_extra
