"""Seeing at every decision: the object filter, the target locator, and a controller that re-aims its goal."""

import numpy as np
import torch

from visirl_planner.config import MpcConfig
from visirl_planner.registry import make_cost
from visirl_planner.task_frame import landmarks
from visirl_planner.tracking import ObjectTrack, SceneTracker
from visirl_testing.linear_dynamics import LinearDynamics

FAR = np.array([0.0, 0.0, 1.0])  # a hand 1 m away: nothing hidden


def _track(**kw):
    return ObjectTrack(**{"clear_radius": 0.12, "gate": 0.02, "agree": 0.015, "smoothing": 0.5, **kw})


def test_object_track_refines_holds_drops_outliers_and_confirms_moves():
    t = _track()
    t.reset([0.5, 0.1])
    assert not t.update([0.51, 0.1], FAR)  # within the gate: smoothed halfway
    np.testing.assert_allclose(t.estimate, [0.505, 0.1])
    assert not t.update([0.7, 0.3], FAR)  # one far frame: an outlier, dropped
    np.testing.assert_allclose(t.estimate, [0.505, 0.1])
    assert not t.update([0.506, 0.1], FAR)  # back: the outlier is forgotten
    assert t.candidate is None
    assert not t.update([0.55, 0.1], FAR)  # the object moved 4.5 cm: first frame a candidate ...
    assert t.update([0.552, 0.1], FAR)  # ... confirmed by the next
    np.testing.assert_allclose(t.estimate, [0.551, 0.1])
    hand = np.array([0.551, 0.1, 0.05])  # the hand 5 cm above it: hidden, the estimate held
    assert not t.update([0.45, 0.0], hand) and not t.update([0.45, 0.0], hand)
    np.testing.assert_allclose(t.estimate, [0.551, 0.1])
    assert not t.update([np.nan, 0.0], FAR)  # a non-finite measurement counts as hidden
    assert t.stats.as_dict() == {"measured": 8, "hidden": 3, "refined": 2, "outliers": 2, "jumps": 1}


def test_scene_tracker_stops_tracking_the_cube_once_grasped_and_skips_an_unseen_target():
    tr = SceneTracker(lambda z: z[0, :2], lambda z: None)
    tr.reset([0.5, 0.0])
    z = np.array([[0.51, 0.0, 1.0]])
    assert tr.update(z, FAR)
    assert not tr.update(z + 0.1, FAR, cube=False)  # held in the hand: not tracked
    assert tr.target.estimate is None and tr.stats()["target"]["measured"] == 0


def _panda_demos(n=6, steps=12, seed=0, rate_std=0.05, base=(0.0,) * 7):
    """Joint paths from home (drifting at `base` + noise rad per step) that close the fingers at step 5 and open
    them at step 9."""
    rng = np.random.default_rng(seed)
    home = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785, 0.04, 0.04])
    qs = []
    for _ in range(n):
        rate = np.concatenate([np.asarray(base) + rng.normal(0, rate_std, 7), [0, 0]])
        q = home + np.arange(steps)[:, None] * rate
        q[5:9, 7:] = 0.025
        qs.append(q)
    return torch.tensor(np.stack(qs), dtype=torch.float32)


def _scene(q, k=4, size=96, seed=1):
    """Keypoints whose keypoint 2 (first frame) encodes each demo's grasp point and keypoint 3 its release
    point (u = 200 x, v = 200 y + 40): a cube and a target a locator can find."""
    cost = make_cost("task_frame", num_keypoints=k, centres=3, image_size=size)
    grasp = cost.grasp_points(q)[:, :2]
    release = torch.stack([cost.fk(qi[landmarks(qi.numpy())[1]])[0][:2] for qi in q])
    z = torch.rand(len(q), q.shape[1], k, 3, generator=torch.Generator().manual_seed(seed)) * size
    for j, xy in ((2, grasp), (3, release)):
        z[:, 0, j, 0], z[:, 0, j, 1] = xy[:, 0] * 200, xy[:, 1] * 200 + 40
    return cost, z, grasp, release


def test_the_target_locator_is_fitted_only_when_the_target_was_seen_in_different_places():
    q = _panda_demos(n=10)
    cost, z, _grasp, release = _scene(q)
    cost.prepare(z, q, 96)
    assert cost.sees_target and int(cost.target_k) == 3
    torch.testing.assert_close(cost.locate_target(z[4, 0]), release[4], atol=5e-3, rtol=0)
    same = q[:1].repeat(10, 1, 1)  # ten identical demos: one release point, no spread
    cost2, z2, _g, _r = _scene(same)
    z2[:, 0, 2, :2] += torch.rand(10, 2, generator=torch.Generator().manual_seed(3))  # the cube keypoint jitters
    cost2.prepare(z2, same, 96)
    assert not cost2.sees_target and cost2.locate_target(z2[0, 0]) is None
    # a checkpoint from before the target locator loads, unfitted
    state = {k: v for k, v in cost.state_dict().items() if not k.startswith("target_")}
    old = make_cost("task_frame", num_keypoints=4, centres=3, image_size=96)
    old.load_state_dict(state)
    assert not old.sees_target and int(old.locator_k) == int(cost.locator_k)


def test_goal_after_the_release_follows_the_seen_target():
    q = _panda_demos(n=10)
    cost, z, grasp, release = _scene(q)
    cost.prepare(z, q, 96)
    z_now = z[3, 0].clone()
    z_now[3, 1] += 0.05 * 200  # the target seen 5 cm further along y than in demo 3
    goal = cost.episode_goal(z, q, z_now)
    assert goal.aim is not None and int(((grasp - goal.aim["cube"]) ** 2).sum(-1).argmin()) == 3
    own = cost.grip_targets(q[3], torch.zeros(2))
    shift = goal.grip - own[1:]
    tg, tr = landmarks(q[3].numpy())
    torch.testing.assert_close(shift[: tg, :2], torch.zeros(tg, 2), atol=5e-3, rtol=0)  # the cube: where it was
    torch.testing.assert_close(shift[tr:, 1], torch.full((len(shift) - tr,), 0.05), atol=5e-3, rtol=0)
    torch.testing.assert_close(shift[tr:, 0], torch.zeros(len(shift) - tr), atol=5e-3, rtol=0)


def test_controller_re_aims_at_a_cube_moved_between_two_decisions():
    from visirl_planner.mpc import MpcController

    q = _panda_demos(n=10)
    cost, z, grasp, _release = _scene(q)
    cost.prepare(z, q, 96)
    cfg = MpcConfig(iterations=1, horizon=3, track=True, track_clear_radius=0.0, max_hold=0, max_retries=0)
    ctrl = MpcController(LinearDynamics(4), cost, cfg)
    z_now = z[3, 0].clone()
    ctrl.reset(cost.episode_goal(z, q, z_now))
    home = q[3, 0].numpy().astype(np.float64)
    ctrl.act(z_now.numpy(), home)
    before = ctrl.goal.grip.clone()
    moved = z_now.clone()
    moved[2, 0] += 0.04 * 200  # the cube pushed 4 cm along x
    ctrl.act(moved.numpy(), home)  # one frame: a candidate, the goal unchanged
    torch.testing.assert_close(ctrl.goal.grip, before)
    ctrl.act(moved.numpy(), home)  # two agreeing frames: the cube moved, the goal follows it
    tg, _tr = landmarks(q[3].numpy())
    shift = ctrl.goal.grip - before
    torch.testing.assert_close(shift[: tg, 0], torch.full((tg,), 0.04), atol=5e-3, rtol=0)
    torch.testing.assert_close(shift[-1], torch.zeros(4), atol=1e-6, rtol=0)  # the release: unchanged
    assert ctrl.track_stats()["cube"]["jumps"] == 1
    # without tracking the same frames leave the goal where it was made
    still = MpcController(LinearDynamics(4), cost, MpcConfig(iterations=1, horizon=3, max_hold=0, max_retries=0))
    still.reset(cost.episode_goal(z, q, z_now))
    for frame in (z_now, moved, moved):
        still.act(frame.numpy(), home)
    torch.testing.assert_close(still.goal.grip, before)
    assert still.track_stats() == {}


def test_the_yaw_term_is_zero_when_the_fingers_are_square_and_the_grasp_gate_waits_for_it():
    from visirl_planner.costs import Trajectory
    from visirl_planner.task_frame import YAW_TOLERANCE

    q = _panda_demos(n=10)
    cost, z, _grasp, _release = _scene(q)
    cost.prepare(z, q, 96)
    goal = cost.episode_goal(z, q, z[3, 0])
    assert goal.yaw is None  # no yaw seen: the hand's yaw is left to the demo
    home = q[3, 0].clone()
    hand = float(cost.fk.yaw(home))
    aimed = cost.aim(goal, goal.aim["cube"], None, yaw=hand + 0.4, yaw_weight=0.1)
    tg, _tr = landmarks(q[3].numpy())
    assert torch.isfinite(aimed.yaw[:tg]).all() and torch.isnan(aimed.yaw[tg:]).all()  # until the grasp

    def yaw_cost(turn):
        joints = home.clone()
        joints[6] += turn  # joint 7 turns the hand about its (downward) axis
        traj = Trajectory(torch.zeros(1, 3, 4, 3), joints.expand(1, 3, 9).clone(), torch.zeros(1, 2, 8))
        return float(cost._terms(traj, aimed)[1])

    square = [yaw_cost(t) for t in (-0.4, -0.4 + np.pi / 2, -0.4 - np.pi / 2)]  # joint 7 turns against yaw
    assert max(square) < 1e-6 < yaw_cost(0.0)  # any quarter turn is square; the demo's own yaw is not
    gate = aimed.gates[0]
    at_grasp = home.clone()
    # put the grasp target where the hand is, so that only the yaw decides whether it has arrived
    aimed.grip[gate, :3] = cost.fk(at_grasp)[0]
    assert cost.hold(aimed, gate, at_grasp.numpy(), 0.01) == gate  # 0.4 rad off: wait
    turned = at_grasp.clone()
    turned[6] -= 0.4 - 0.5 * YAW_TOLERANCE
    assert cost.hold(aimed, gate, turned.numpy(), 0.01) is None


def test_a_cube_seen_to_move_late_sends_the_hand_back_up_before_the_grasp():
    from visirl_planner.mpc import MpcController

    q = _panda_demos(n=10, rate_std=0.005, base=(0, 0.06, 0, 0.04, 0, -0.02, 0))  # the hand comes down 1.3 cm a step
    cost, z, _grasp, _release = _scene(q)
    cost.prepare(z, q, 96)
    cfg = MpcConfig(iterations=1, horizon=3, track=True, track_clear_radius=0.0, max_hold=0, max_retries=0,
                    reapproach_height=0.02)
    ctrl = MpcController(LinearDynamics(4), cost, cfg)
    z_now = z[3, 0].clone()
    ctrl.reset(cost.episode_goal(z, q, z_now))
    gate = ctrl.goal.gates[0]
    grip = ctrl.goal.grip
    for t in range(gate - 1):  # follow the demo down towards its grasp
        ctrl.act(z_now.numpy(), q[3, t].numpy().astype(np.float64))
    moved = z_now.clone()
    moved[2, 0] += 0.04 * 200
    low = q[3, gate].numpy().astype(np.float64)
    ctrl.act(moved.numpy(), low)
    ctrl.act(moved.numpy(), low)  # confirmed: the cube moved while the hand is low
    assert ctrl.reapproaches == 1 and ctrl.rising is not None
    row = ctrl.rising[0]
    assert float(grip[row, 2]) - float(grip[gate, 2]) >= 0.02 and row < gate
    # the next plans aim at that row and wait there while the hand is low
    ctrl.act(moved.numpy(), low)
    assert ctrl.rising is not None and ctrl.goal_step == max(row - 1, 0) + 1  # (one more once it has acted)
