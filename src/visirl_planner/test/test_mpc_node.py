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
from visirl_description.panda import COMMAND_LOWER, COMMAND_UPPER, JOINT_NAMES
from visirl_compute.checkpoint import save_checkpoint
from visirl_ros.convert import arrays_to_joint_state, keypoints_to_msg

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
    with pytest.raises(ValueError, match="task_frame cost needs .* demonstrations' joints"):
        _node(make_node, files, cost="task_frame")  # this goal file holds keypoints only


def test_goal_files_keep_the_demonstrations_joints_and_commands(tmp_path):
    from visirl_planner.goals import GoalError, load_goal, load_goal_demos

    kp, q, u = np.ones((2, 4, K, 3)), np.zeros((2, 4, 9)), np.zeros((2, 4, 8))
    q[1, 2, 3] = 0.5
    save_goal(tmp_path / "g.npz", kp, 96, joints=q, commands=u)
    kp2, size, q2, u2 = load_goal_demos(tmp_path / "g.npz", expected_k=K)
    assert size == 96 and q2.shape == (2, 4, 9) and u2.shape == (2, 4, 8) and q2[1, 2, 3] == 0.5
    assert load_goal(tmp_path / "g.npz")[0].shape == (2, 4, K, 3)
    save_goal(tmp_path / "one.npz", kp[0], 96, joints=q[0], commands=u[0])  # one demonstration: D = 1
    assert load_goal_demos(tmp_path / "one.npz")[2].shape == (1, 4, 9)
    with pytest.raises(GoalError, match="joints must be"):
        save_goal(tmp_path / "bad.npz", kp, 96, joints=q[:, :3])
    np.savez(tmp_path / "nan.npz", keypoints=kp, image_size=np.array(96), joints=np.full((2, 4, 9), np.nan))
    with pytest.raises(GoalError, match="nan.npz: joints must be finite"):
        load_goal_demos(tmp_path / "nan.npz")


def test_sim_steps_mode_answers_every_step_and_ramps_between_decisions(make_node, spin_until, files):
    """A lockstep simulator's steps in (keypoints, joints, status with one stamp), one command per step out:
    a decision at steps 0 and 6, the same as the in-process controller's, ramped over the steps in between."""
    from builtin_interfaces.msg import Time

    from visirl_dynamics.train import load_dynamics
    from visirl_msgs.msg import EpisodeStatus
    from visirl_planner.config import MpcConfig
    from visirl_planner.costs import Goal
    from visirl_planner.registry import make_cost
    from visirl_planner.goals import load_goal
    from visirl_planner.mpc import MpcController
    from visirl_description.actions import CommandRamp

    node = _node(make_node, files, step_mode="sim_steps")
    got, pub_kp, pub_q = _io(make_node)
    pub_st = make_node("status").create_publisher(EpisodeStatus, "/visirl/episode", 10)
    assert spin_until(lambda: pub_kp.get_subscription_count() > 0 and pub_q.get_subscription_count() > 0
                      and pub_st.get_subscription_count() > 0)
    rng = np.random.default_rng(0)
    kps = [np.concatenate([rng.uniform(20, 40, (K, 2)), np.ones((K, 1))], 1) for _ in range(8)]
    qs = [HOME + np.concatenate([rng.normal(0, 0.02, 7), [0, 0]]) for _ in range(8)]
    for step in range(8):
        stamp = Time(sec=100 + step)
        kp_msg = keypoints_to_msg(kps[step], 64, 64)
        q_msg = arrays_to_joint_state(JOINT_NAMES, qs[step])
        st = EpisodeStatus(episode=3, seed=1, step=step)
        for m in (st, q_msg, kp_msg):  # out of order on purpose: the node pairs them by stamp
            m.header.stamp = stamp
        pub_st.publish(st)
        pub_q.publish(q_msg)
        pub_kp.publish(kp_msg)
        assert spin_until(lambda step=step: len(got) == step + 1), step
    assert node.plans == 2
    # The same decisions and ramp in process.
    cfg = MpcConfig(iterations=3)
    ctrl = MpcController(load_dynamics(files / "dyn.safetensors"), make_cost("keypoint_goal", num_keypoints=K), cfg)
    ctrl.reset(Goal.nearest_relative(torch.from_numpy(load_goal(files / "goal.npz")[0]), torch.from_numpy(kps[0]))[0])
    ramp = CommandRamp(6)
    ramp.reset(qs[0][:8])
    expected, q_decided = [], qs[0]
    for step in range(8):
        if ramp.due(step):
            ramp.decide(ctrl.act(kps[step], qs[step], q_prev=q_decided, t=step // 6))
            q_decided = qs[step]
        expected.append(ramp.command(step))
    np.testing.assert_allclose(np.array(got), np.array(expected), atol=1e-6)
    steps = np.diff(np.array(got[:6]), axis=0)
    np.testing.assert_allclose(steps, np.repeat(steps[:1], 5, axis=0), atol=1e-9)  # linear between decisions


def test_command_ramp_and_nearest_relative_goal():
    from visirl_planner.costs import Goal
    from visirl_description.actions import CommandRamp

    ramp = CommandRamp(3)
    ramp.reset(np.zeros(8))
    assert ramp.due(0)
    ramp.decide(np.full(8, 3.0))
    assert [ramp.command(k)[0] for k in range(3)] == [1.0, 2.0, 3.0] and not ramp.due(1) and ramp.due(3)
    demos = torch.zeros(2, 4, K, 3)
    demos[1, :, :, :2] = 40.0
    demos[1, :, 0, 0] += torch.arange(4.0)  # demo 1 moves keypoint 0 right by 1 px per step
    goal, idx = Goal.nearest_relative(demos, torch.full((K, 3), 38.0))
    assert idx == 1 and goal.steps == 3 and goal.total == 3
    np.testing.assert_allclose(goal.z[:, 0, 0].numpy(), [39.0, 40.0, 41.0])  # steps 1..3, shifted to start at 38
