"""The pick-and-place world: determinism, the success predicate, commands and their limits, the camera."""

import math

import numpy as np
import pytest

from visirl_sim.config import SimConfig
from visirl_sim.expert import ScriptedExpert
from visirl_sim.panda_env import PandaPickPlaceEnv
from visirl_description.panda import COMMAND_LOWER, COMMAND_UPPER


@pytest.fixture(scope="module")
def env():
    e = PandaPickPlaceEnv(SimConfig(render_segmentation=True))
    yield e
    e.close()


def _rollout(env, seed, steps=20):
    obs = env.reset(seed)
    images, joints = [obs.rgb], [obs.joint_position]
    cmd = env.last_command
    for k in range(steps):
        cmd = cmd + np.array([0.01, -0.01, 0.01, 0.01, 0, 0.01, 0, -0.001])
        obs, _ = env.step(cmd)
        images.append(obs.rgb)
        joints.append(obs.joint_position)
    return np.stack(images), np.stack(joints), env.privileged().small_cube_pose


def test_same_seed_same_episode(env):
    a = _rollout(env, 3)
    b = _rollout(env, 3)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    c = _rollout(env, 4)
    assert not np.array_equal(a[2], c[2])  # another seed: the cube is elsewhere


def test_same_seed_across_instances():
    e1, e2 = PandaPickPlaceEnv(), PandaPickPlaceEnv()
    try:
        for x, y in zip(_rollout(e1, 9, 10), _rollout(e2, 9, 10)):
            np.testing.assert_array_equal(x, y)
    finally:
        e1.close()
        e2.close()


def test_spawn_region_and_distance(env):
    cfg = env.config
    for seed in range(30):
        env.reset(seed)
        x, y, z = env.privileged().small_cube_pose[:3]
        assert cfg.region_x[0] <= x <= cfg.region_x[1] and cfg.region_y[0] <= y <= cfg.region_y[1]
        assert math.hypot(x - cfg.big_cube_xy[0], y - cfg.big_cube_xy[1]) >= cfg.min_cube_distance
        assert z == pytest.approx(cfg.small_cube_size / 2, abs=1e-3)


def _place_cube(env, xyz, steps: int = 45):
    """Put the small cube at xyz and step; the outcome of each step."""
    env.client.resetBasePositionAndOrientation(env.small_cube, list(xyz), [0, 0, 0, 1])
    env.client.resetBaseVelocity(env.small_cube, [0, 0, 0], [0, 0, 0])
    return [env.step(None, render=False)[1] for _ in range(steps)]


def test_success_when_resting_on_top_for_the_hold_time(env):
    """Success is decided once the cube has rested on the target for success_hold_s (30 steps), not before."""
    from visirl_sim.success import hold_steps

    env.reset(0)
    cfg = env.config
    assert hold_steps(cfg) == 30
    top = cfg.big_cube_size + cfg.small_cube_size / 2 + 0.002
    outcomes = _place_cube(env, (cfg.big_cube_xy[0] + 0.01, cfg.big_cube_xy[1] - 0.01, top))
    first = next(k for k, o in enumerate(outcomes) if o.success)
    assert env.is_success() and outcomes[first].done
    # it settles within a few steps, then 30 steps at rest; no success decided inside the hold
    assert 29 <= first <= 36 and not any(o.success or o.done for o in outcomes[:first])


def test_a_cube_that_slides_off_is_no_success(env):
    """On top for a moment, pushed off by the arm's swing: the streak breaks and nothing is counted."""
    env.reset(0)
    cfg = env.config
    top = cfg.big_cube_size + cfg.small_cube_size / 2 + 0.002
    env.client.resetBasePositionAndOrientation(env.small_cube, [cfg.big_cube_xy[0] + 0.03, cfg.big_cube_xy[1], top],
                                               [0, 0, 0, 1])
    env.client.resetBaseVelocity(env.small_cube, [0.8, 0, 0], [0, 0, 0])  # sliding off at 80 cm/s
    outcomes = [env.step(None, render=False)[1] for _ in range(45)]
    assert not any(o.success for o in outcomes) and not env.is_success()


def test_success_monitor_and_the_bag_recheck_agree_on_recorded_poses():
    """The two sides of visirl_sim.success on one trajectory: resting, then sliding, then resting again."""
    from visirl_sim.config import SimConfig
    from visirl_sim.success import SuccessMonitor, hold_steps, placed_steps

    cfg = SimConfig()
    n = hold_steps(cfg)
    top = cfg.big_cube_size + cfg.small_cube_size / 2
    t = 3 * n
    cube = np.tile([*cfg.big_cube_xy, top], (t, 1))
    cube[n - 5: n, 0] += np.linspace(0, 0.02, 5)  # slides 2 cm within 5 steps (12 cm/s) before rest #2
    cube[n:, 0] += 0.02
    big = np.tile([*cfg.big_cube_xy, cfg.big_cube_size / 2], (t, 1))
    gripper = cube + [0, 0, 0.2]  # far away: released
    opening = np.full(t, 0.08)
    ok = placed_steps(cube, big, gripper, opening, cfg)
    assert ok[: n - 5].all() and not ok[n - 5: n - 1].any() and ok[n - 1:].all()  # speed: motion out of a step
    monitor = SuccessMonitor(cfg)
    velocity = np.concatenate([np.diff(cube[:, 0]), [0.0]]) * cfg.control_hz
    done = [monitor.update(c, cfg.big_cube_xy, [v, 0, 0], [0, 0, 0], 0) for c, v in zip(cube, velocity)]
    assert done.index(True) == 2 * n - 2  # the first streak broke at the slide; the second lasted n steps
    assert monitor.longest >= n and list(ok).index(True, n - 5) + n - 1 == done.index(True)  # both sides agree
    # held (the fingers shut on it, the hand at it): never placed from the bag, never from the contacts
    assert not placed_steps(cube, big, cube, np.full(t, 0.05), cfg).any()
    assert not SuccessMonitor(cfg).update(cube[0], cfg.big_cube_xy, [0, 0, 0], [0, 0, 0], robot_contacts=2)


def test_no_success_beside_the_target(env):
    env.reset(0)
    cfg = env.config
    outcome = _place_cube(env, (cfg.big_cube_xy[0] + 0.12, cfg.big_cube_xy[1], cfg.small_cube_size / 2))[-1]
    assert not env.is_success() and not outcome.success
    assert env.failure_reason() in ("cube dropped beside the target", "cube on the ground")


def test_no_success_while_still_held(env):
    """Carried by the expert and held above/on the target: not a success until released."""
    obs = env.reset(1)
    pv = env.privileged()
    expert = ScriptedExpert(env.config)
    expert.reset(obs.joint_position, pv.small_cube_pose, pv.big_cube_pose, 1)
    while expert.phase != "release":
        obs, outcome = env.step(expert.act(obs.joint_position), render=False)
        assert not outcome.success, expert.phase
    assert env.privileged().small_cube_pose[2] > env.config.big_cube_size  # above the target, in the grip
    assert not env.is_success()
    assert "held" in env.failure_reason() or "gripper" in env.failure_reason()


@pytest.mark.parametrize("seed", [0, 7, 12345])
def test_expert_succeeds(env, seed):
    obs = env.reset(seed)
    pv = env.privileged()
    expert = ScriptedExpert(env.config)
    expert.reset(obs.joint_position, pv.small_cube_pose, pv.big_cube_pose, seed)
    phases = []
    while not expert.done:
        obs, outcome = env.step(expert.act(obs.joint_position), render=False)
        phases.append(expert.phase)
        assert env.step_count < env.config.max_steps
    assert env.is_success()
    assert [p for k, p in enumerate(phases) if k == 0 or phases[k - 1] != p][:4] == [
        "approach", "descend", "close", "lift"]


@pytest.mark.parametrize("noise", [0.0, 0.3])
def test_the_expert_in_the_end_effector_action_space_ramps_to_one_action_per_5hz_step(env, noise):
    """action_space="cartesian": one end-effector action per 5 Hz step (from_demo of the step's last command
    gives it back: what a dynamics model of those actions reads), the command ramped over the step's 6 control
    steps from the last one; noise-free it still does the task."""
    from visirl_description.actions import ActionSpace
    from visirl_sim.expert import ExpertConfig

    seed = 7
    obs = env.reset(seed)
    pv = env.privileged()
    expert = ScriptedExpert(env.config, ExpertConfig(action_space="cartesian", action_noise_std=noise))
    expert.reset(obs.joint_position, pv.small_cube_pose, pv.big_cube_pose, seed)
    space, commands, joints = ActionSpace(), [obs.last_command.copy()], [obs.joint_position.copy()]
    while not expert.done and env.step_count < env.config.max_steps:
        obs, _ = env.step(expert.act(obs.joint_position), render=False)
        commands.append(obs.last_command.copy())
        joints.append(obs.joint_position.copy())
    c = np.array(commands)
    for t in range(0, len(c) - 7, 6):  # within a step the commands lie on the line to its last one
        ramp = c[t + 1:t + 7]
        line = c[t] + np.arange(1, 7)[:, None] / 6 * (ramp[-1] - c[t])
        np.testing.assert_allclose(ramp, np.clip(line, ramp.min(0), ramp.max(0)), atol=1e-9)
        again = space.command(space.from_demo(joints[t], ramp[-1]), joints[t])  # the action read off, executed
        assert np.linalg.norm(space.grasp_position(again) - space.grasp_position(ramp[-1])) < 3e-3  # the IK's 8 iterations
        assert abs(space.hand_yaw(again) - space.hand_yaw(ramp[-1])) < 1e-2 and abs(again[7] - ramp[-1][7]) < 1e-9
    if not noise:
        assert env.is_success()


def test_commands_are_validated_and_clamped(env):
    env.reset(0)
    with pytest.raises(ValueError, match="8 values"):
        env.step([0.0] * 5)
    with pytest.raises(ValueError, match="NaN"):
        env.step([float("nan")] * 8)
    env.step([10.0] * 8, render=False)
    np.testing.assert_array_equal(env.last_command, np.minimum(10.0, COMMAND_UPPER))
    env.step([-10.0] * 9, render=False)  # 9 values: both fingers
    np.testing.assert_array_equal(env.last_command, np.maximum(-10.0, COMMAND_LOWER))


def test_joint_speed_limited(env):
    """A far target is approached no faster than the URDF velocity limits."""
    env.reset(0)
    target = env.last_command
    target[0] += 2.0
    obs, _ = env.step(target, render=False)
    assert abs(obs.joint_velocity[0]) <= 2.175 * 1.05


def test_camera_and_projection(env):
    obs = env.reset(5)
    n = env.config.image_size
    assert obs.rgb.shape == (n, n, 3) and obs.rgb.dtype == np.uint8
    pv = env.privileged()
    for name, body in (("small_cube", env.small_cube), ("big_cube", env.big_cube)):
        u, v = pv.pixels[name]
        ys, xs = np.nonzero(obs.segmentation == body)
        assert len(xs) > 0, f"{name} not visible"
        assert abs(u - xs.mean()) < 2.0 and abs(v - ys.mean()) < 2.0, (name, u, v, xs.mean(), ys.mean())


def test_two_cameras_render_side_by_side_and_project_into_their_view(env):
    one = env.reset(5).rgb
    with PandaPickPlaceEnv(SimConfig(render_segmentation=True, camera_views=2)) as two_env:
        obs = two_env.reset(5)
        n = two_env.config.image_size
        assert obs.rgb.shape == (n, 2 * n, 3) and obs.segmentation.shape == (n, 2 * n)
        np.testing.assert_array_equal(obs.rgb[:, :n], one)  # the left view is the one-camera image
        assert np.abs(obs.rgb[:, n:].astype(int) - one).mean() > 5  # the right view is another camera
        for body in (two_env.small_cube, two_env.big_cube):
            pos = np.asarray(two_env.client.getBasePositionAndOrientation(body)[0])
            for view in (0, 1):
                u, v = two_env.project(pos[None], view)[0]
                ys, xs = np.nonzero(obs.segmentation[:, view * n:(view + 1) * n] == body)
                assert len(xs) > 0 and abs(u - view * n - xs.mean()) < 2.0 and abs(v - ys.mean()) < 2.0
    with pytest.raises(ValueError, match="camera_views"):
        SimConfig(camera_views=3)


def test_big_cube_jitter_moves_the_target_per_seed_and_keeps_the_spawn_distance():
    cfg = SimConfig(big_cube_jitter=0.05)
    with PandaPickPlaceEnv(cfg) as a, PandaPickPlaceEnv(cfg) as b:
        seen = []
        for seed in range(8):
            a.reset(seed)
            b.reset(seed)
            big = np.asarray(a.client.getBasePositionAndOrientation(a.big_cube)[0][:2])
            small = np.asarray(a.client.getBasePositionAndOrientation(a.small_cube)[0][:2])
            np.testing.assert_allclose(big, a.big_cube_xy, atol=1e-6)
            np.testing.assert_array_equal(a.big_cube_xy, b.big_cube_xy)  # same seed, same scene
            assert np.all(np.abs(big - np.asarray(cfg.big_cube_xy)) <= 0.05 + 1e-9)
            assert np.linalg.norm(small - big) >= cfg.min_cube_distance - 1e-9
            seen.append(big)
        assert np.ptp(np.asarray(seen), axis=0).min() > 0.02  # it does move
    with PandaPickPlaceEnv() as fixed:
        fixed.reset(3)
        np.testing.assert_array_equal(fixed.big_cube_xy, SimConfig().big_cube_xy)
    with pytest.raises(ValueError, match="big_cube_jitter"):
        SimConfig(big_cube_jitter=0.5)


def test_config_validation():
    with pytest.raises(ValueError, match="multiple of control_hz"):
        SimConfig(physics_hz=250)
    with pytest.raises(ValueError, match="image_size"):
        SimConfig(image_size=4)
    with pytest.raises(ValueError, match="unknown field"):
        SimConfig.from_mapping({"image_sise": 64})
    assert SimConfig.from_mapping({"image_size": 96, "big_cube_xy": [0.5, 0.1]}).big_cube_xy == (0.5, 0.1)


def test_scene_families_moved_target_and_pushed_cube():
    moved = SimConfig().with_scenes("moved_target")
    assert moved.big_cube_jitter == 0.08 and not moved.pushes
    with pytest.raises(ValueError, match="unknown scenes"):
        SimConfig().with_scenes("windy")
    with pytest.raises(ValueError, match="push_distance"):
        SimConfig(push_distance=(0.06, 0.04))
    cfg = SimConfig(image_size=32).with_scenes("pushed_cube")
    with PandaPickPlaceEnv(cfg) as a, PandaPickPlaceEnv(cfg) as b, PandaPickPlaceEnv(SimConfig(image_size=32)) as plain:
        for seed in (0, 7):
            plain.reset(seed)
            pushes = []
            for env in (a, b):
                obs = env.reset(seed)
                pv = env.privileged()
                # the scene itself is the default one: the push has its own random numbers
                np.testing.assert_array_equal(pv.small_cube_pose, plain.privileged().small_cube_pose)
                assert len(pv.push) == 0
                start = pv.small_cube_pose[:3].copy()
                expert = ScriptedExpert(env.config)
                expert.reset(obs.joint_position, pv.small_cube_pose, pv.big_cube_pose, seed)
                first_near = None
                for _ in range(120):
                    obs, _ = env.step(expert.act(obs.joint_position), render=False)
                    p = env.privileged()
                    if first_near is None and np.linalg.norm(p.gripper_pose[:3] - start) <= cfg.push_trigger:
                        first_near = env.step_count
                        cube = p.small_cube_pose[:3]
                    if len(p.push):
                        pushes.append(p.push)
                        break
                assert first_near is not None and p.push[0] == first_near  # the first step within 10 cm
                step = np.asarray(cube[:2]) - start[:2]
                np.testing.assert_allclose(step, p.push[1:], atol=1e-4)  # it moved by what is recorded
                assert 0.04 - 1e-9 <= np.linalg.norm(step) <= 0.06 + 1e-9 and abs(cube[2] - start[2]) < 1e-3
                assert np.linalg.norm(cube[:2] - env.big_cube_xy) >= cfg.min_cube_distance - 1e-9
            np.testing.assert_array_equal(pushes[0], pushes[1])  # same seed, same push


def test_the_bag_recheck_exempts_only_the_first_step_of_the_final_streak_from_the_speed_test():
    """A cube that moves a little just after the step the simulator saw it at rest (a settling bounce): the
    bag's forward difference cannot tell, so that one step may fail the speed test alone; any other may not."""
    from types import SimpleNamespace

    from visirl_sim.config import SimConfig
    from visirl_sim.success import hold_steps, success_from_episode

    cfg = SimConfig()
    n = hold_steps(cfg)
    top = cfg.big_cube_size + cfg.small_cube_size / 2

    def episode(moving_step: int):
        t = n + 10
        cube = np.tile([*cfg.big_cube_xy, top], (t, 1))
        cube[moving_step + 1:, 0] += 0.0015  # 4.5 cm/s out of this step
        big = np.tile([*cfg.big_cube_xy, cfg.big_cube_size / 2], (t, 1))
        return SimpleNamespace(small_cube=cube, big_cube=big, gripper=cube + [0, 0, 0.2],
                               finger_opening=np.full(t, 0.08))

    assert success_from_episode(episode(10), cfg)  # the first step of the last n
    assert not success_from_episode(episode(11), cfg)  # the second: a cube still moving
    far = episode(10)
    far.gripper = far.small_cube.copy()  # held at the first step too: not only the speed fails there
    far.finger_opening[10] = 0.05
    assert not success_from_episode(far, cfg)


def test_a_lazy_observation_renders_the_same_images_once_and_only_in_its_step(env):
    from visirl_sim.panda_env import LazyObservation

    env.reset(seed=7)
    eager = env.observe(render=True)
    lazy = env.observe(render="lazy")
    assert isinstance(lazy, LazyObservation) and vars(lazy)["_images"] is None  # nothing rendered yet
    np.testing.assert_array_equal(lazy.rgb, eager.rgb)
    np.testing.assert_array_equal(lazy.depth, eager.depth)
    assert vars(lazy)["_env"] is None  # once rendered it holds arrays and numbers only
    np.testing.assert_array_equal(lazy.joint_position, eager.joint_position)
    stale, _ = env.step(None, render="lazy")
    env.step(None, render=False)
    with pytest.raises(RuntimeError, match="after the simulator advanced"):
        stale.rgb
