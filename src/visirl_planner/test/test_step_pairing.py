"""StepPairing (a lockstep simulator's steps in, one command each out) and send_command, without a ROS graph."""

import numpy as np

from visirl_description.panda import COMMAND_LOWER, COMMAND_UPPER, JOINT_NAMES
from visirl_msgs.msg import EpisodeStatus
from visirl_description.actions import CommandRamp
from visirl_planner.step_pairing import StepPairing, send_command
from visirl_ros.convert import arrays_to_joint_state, keypoints_to_msg

K = 3


class _Controller:
    """Records the resets and decisions; decides joints[:8] + 0.1 x (the decision's index + 1)."""

    def __init__(self):
        self.calls = []

    def reset(self, kp, q):
        self.calls.append(("reset", float(kp[0, 0]), float(q[0])))

    def decide(self, kp, q, q_prev, decision, wrist):
        self.calls.append(("decide", float(kp[0, 0]), float(q[0]), float(q_prev[0]), decision, wrist))
        return q[:8] + 0.1 * (decision + 1)


def _messages(episode, step, x):
    """The keypoints (x in the first one), joints (x in the first one) and status of one step."""
    kp = np.full((K, 3), 1.0)
    kp[0, 0] = x
    q = np.zeros(9)
    q[0] = x
    status = EpisodeStatus(episode=episode, step=step)
    return keypoints_to_msg(kp, 64, 64), arrays_to_joint_state(JOINT_NAMES, q), status


def _pairing(controller, problems=None):
    bad = (lambda kind, text, **kw: problems.append((kind, text))) if problems is not None else None
    return StepPairing(3, K, bad, controller.reset, controller.decide)


def test_decisions_every_per_step_steps_ramped_between_and_a_reset_per_episode():
    ctrl = _Controller()
    pairing = _pairing(ctrl)
    got = [pairing(*_messages(7, step, float(step))) for step in range(5)]
    got += [pairing(*_messages(8, step, 10.0 + step)) for step in range(2)]  # the next episode
    assert ctrl.calls == [("reset", 0.0, 0.0), ("decide", 0.0, 0.0, 0.0, 0, None),
                          ("decide", 3.0, 3.0, 0.0, 1, None),  # q_prev: the joints at the last decision
                          ("reset", 10.0, 10.0), ("decide", 10.0, 10.0, 10.0, 0, None)]
    ramp = CommandRamp(3)  # what the commands are: the in-process ramp of the same decisions
    ramp.reset(np.zeros(8))
    ramp.decide(np.full(8, 0.1))
    expected = [ramp.command(s) for s in range(3)]
    q3 = np.zeros(8)
    q3[0] = 3.0
    ramp.decide(q3 + 0.2)
    expected += [ramp.command(s) for s in range(3, 5)]
    ramp.reset(np.concatenate([[10.0], np.zeros(7)]))
    ramp.decide(np.concatenate([[10.1], np.full(7, 0.1)]))
    expected += [ramp.command(s) for s in range(2)]
    np.testing.assert_allclose(np.array(got), np.array(expected))


def test_step_zero_of_the_same_episode_number_resets_too():
    ctrl = _Controller()
    pairing = _pairing(ctrl)
    for step in (0, 1, 0):
        pairing(*_messages(1, step, 0.0))
    assert [c[0] for c in ctrl.calls] == ["reset", "decide", "reset", "decide"]


def test_a_step_that_does_not_decode_is_reported_and_dropped():
    ctrl, problems = _Controller(), []
    pairing = _pairing(ctrl, problems)
    kp_msg, js_msg, status = _messages(1, 0, 0.0)
    kp_msg.x[0] = float("nan")
    assert pairing(kp_msg, js_msg, status) is None
    short = keypoints_to_msg(np.ones((K - 1, 3)), 64, 64)
    assert pairing(short, js_msg, status) is None
    assert ctrl.calls == [] and pairing.episode is None
    assert len(problems) == 2 and all(text.startswith("dropped a step: ") for _kind, text in problems)


class _Publisher:
    def __init__(self):
        self.sent = []

    def publish(self, msg):
        self.sent.append(list(msg.data))


def test_send_command_clamps_to_the_joint_limits_and_sends_no_non_finite_command():
    pub, problems = _Publisher(), []
    bad = lambda kind, text, level="warning": problems.append((kind, text, level))  # noqa: E731
    sent = send_command(pub, COMMAND_UPPER + 1.0, bad, "the agent")
    np.testing.assert_array_equal(sent, COMMAND_UPPER)
    assert pub.sent == [COMMAND_UPPER.tolist()]
    assert send_command(pub, np.full(8, np.nan), bad, "the agent") is None and len(pub.sent) == 1
    assert problems == [("command", "the agent produced a non-finite command: not sent", "error")]
    np.testing.assert_array_equal(send_command(pub, COMMAND_LOWER - 1.0, bad, "x"), COMMAND_LOWER)
