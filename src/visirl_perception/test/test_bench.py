"""`bench keypoints`' quality figures with two camera views, on episodes made in process."""

import numpy as np
import pytest
import yaml

from visirl_perception.bench import format_report, linear_probe, object_pixels, quality, recorded_sim_config
from visirl_perception.keypoint_net import KeypointConfig, KeypointDetector
from visirl_sim.config import SimConfig
from visirl_sim.dataset import Episode
from visirl_sim.expert import ScriptedExpert
from visirl_sim.panda_env import PandaPickPlaceEnv

SIM = SimConfig(image_size=32, camera_views=2)


def _episode(env: PandaPickPlaceEnv, seed: int, every: int = 6) -> Episode:
    """The expert's episode at 5 Hz as an Episode (images, poses and view-0 projections, as a bag gives them)."""
    obs = env.reset(seed)
    pv = env.privileged()
    expert = ScriptedExpert(env.config)
    expert.reset(obs.joint_position, pv.small_cube_pose, pv.big_cube_pose, seed)
    rows = []
    while not expert.done and env.step_count < 400:
        if env.step_count % every == 0:
            pv = env.privileged()
            rows.append((obs.rgb, obs.joint_position, pv.small_cube_pose, pv.big_cube_pose, pv.gripper_pose,
                         pv.finger_opening, np.stack([pv.pixels[k] for k in ("small_cube", "big_cube", "gripper")]),
                         obs.depth if obs.depth is not None else np.zeros(0)))
        obs, _ = env.step(expert.act(obs.joint_position))
    cols = [np.stack(c) for c in zip(*rows)]
    t = len(rows)
    return Episode(f"ep{seed}", 5.0, np.arange(t) * every, np.arange(t), cols[0], cols[1], np.zeros((t, 9)),
                   np.zeros((t, 8)), cols[2], cols[3], cols[4], cols[5], cols[6], seed=seed,
                   depth=cols[7] if env.config.render_depth else None)


@pytest.fixture(scope="module")
def episodes():
    with PandaPickPlaceEnv(SIM) as env:
        return [_episode(env, s) for s in (1, 2, 3, 4)]


def test_arm_links_are_projected_from_the_recorded_joints(episodes):
    from visirl_perception.bench import link_pixels
    from visirl_description.panda import ARM_LINK_NAMES
    from visirl_sim.robot import PandaKinematics

    kin = PandaKinematics()
    try:
        pix = link_pixels(episodes[0], SIM, 0, kin)
    finally:
        kin.close()
    assert pix.shape == (len(episodes[0]), len(ARM_LINK_NAMES), 2)
    # The hand sits 0.105 m above the grasp point: its projection is a few pixels from the gripper's.
    hand = pix[:, ARM_LINK_NAMES.index("hand")]
    assert np.all(np.linalg.norm(hand - episodes[0].pixels[:, 2], axis=1) < 6.0)


def test_labels_are_projected_into_each_view(episodes):
    with PandaPickPlaceEnv(SIM) as env:
        env.reset(1)
        pv = env.privileged()
        pts = np.stack([pv.small_cube_pose[:3], pv.big_cube_pose[:3], pv.gripper_pose[:3]])
        right = env.project(pts, view=1)
    np.testing.assert_allclose(object_pixels(episodes[0], SIM, 1)[0], right, atol=1e-6)
    np.testing.assert_array_equal(object_pixels(episodes[0], SIM, 0), episodes[0].pixels)
    assert np.all((right[:, 0] >= 32) & (right[:, 0] < 64))


def test_two_view_quality_reports_every_keypoint_in_its_view_and_a_3d_ceiling(episodes):
    det = KeypointDetector(KeypointConfig(num_keypoints=4, image_size=32, views=2)).eval()
    q = quality(det, episodes[:3], episodes[3:], SIM)
    assert [a["view"] for a in q["keypoint_objects"]] == [0, 0, 1, 1]
    assert set(q["objects_followed"]) == {"small_cube", "big_cube", "gripper", "arm"}
    for probe in ("linear", "linear_huber", "quadratic"):
        assert len(q[probe]["small_cube_position"]["r2"]) == 3
    report = format_report({"num_keypoints": 4, "views": 2, "image_size": 32, "quality": q,
                            "jitter": {"noise_std_levels": 2, "mean_px": 0.1, "max_px": 0.2},
                            "speed": {"frames_per_s_1_thread": 300, "frames_per_s_2_thread": 400},
                            "node_latency": {"p50_ms": 5.0, "p95_ms": 7.0, "received": 3, "sent": 3}})
    assert "Huber fit" in report and report.count("target R^2 >= 0.95 and <= 1 cm: ") == 4, report
    # True projections in two views fix a point in 3D: a perfect keypoint's probe is within about a
    # centimetre, several times better than from the left view alone.
    import dataclasses

    left = [dataclasses.replace(e, images=e.images[:, :, :32]) for e in episodes]
    one = quality(KeypointDetector(KeypointConfig(num_keypoints=2, image_size=32)).eval(), left[:3], left[3:],
                  SIM.replace(camera_views=1))
    for name in ("small_cube_position", "gripper_position"):
        two_err = q["true_pixel_probe"][name]["mean_error_cm"]
        assert two_err < 2.0 and two_err < 0.5 * one["true_pixel_probe"][name]["mean_error_cm"], (name, two_err, one)


def test_with_depth_the_report_has_the_3d_probe_and_a_lifted_true_pixel_fixes_the_cube():
    """One RGB-D view: the probe from keypoints lifted with the depth image is reported with its targets, and
    the true projection lifted with the depth there locates the cube in 3D to about a centimetre, where the
    same pixel without depth cannot once the cube is lifted."""
    sim = SimConfig(image_size=32, render_depth=True)
    with PandaPickPlaceEnv(sim) as env:
        eps = [_episode(env, s) for s in (1, 2, 3, 4)]
    q = quality(KeypointDetector(KeypointConfig(num_keypoints=2, image_size=32)).eval(), eps[:3], eps[3:], sim)
    p3 = q["probe_3d"]
    assert p3["frames_without_depth_at_a_keypoint"] == 0
    cube = p3["small_cube_position"]["true_pixel_with_depth"]["median_error_cm"]
    assert cube < 1.5 and cube < 0.5 * q["true_pixel_probe"]["small_cube_position"]["mean_error_cm"], (cube, q)
    report = format_report({"num_keypoints": 2, "views": 1, "image_size": 32, "quality": q,
                            "jitter": {"noise_std_levels": 2, "mean_px": 0.1, "max_px": 0.2},
                            "speed": {"frames_per_s_1_thread": 300, "frames_per_s_2_thread": 400},
                            "node_latency": {"p50_ms": 5.0, "p95_ms": 7.0, "received": 3, "sent": 3},
                            "node_latency_3d": {"threads": 1, "p50_ms": 6.0, "p95_ms": 8.0, "received": 3,
                                                "sent": 3}})
    assert "3D keypoints" in report and "target median <= 0.5 cm" in report and "target p95 <= 15 ms: met" in report
    assert report.count("best single keypoint") == 2 and 0 <= p3["small_cube_position"]["best_keypoint"]["keypoint"] < 2


def test_the_recorded_cameras_are_read_and_must_agree(tmp_path):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    for d, sim in ((a, {"camera_views": 2, "camera_fov_deg": 20.0, "big_cube_jitter": 0.05}),
                   (b, {"camera_views": 2, "camera_fov_deg": 20.0}), (c, {})):
        d.mkdir()
        (d / "episodes.yaml").write_text(yaml.safe_dump({"kind": "explore", "sim": sim}))
    cfg = recorded_sim_config([a, b], 96)  # the scene (big_cube_jitter) may differ, the cameras may not
    assert (cfg.camera_views, cfg.camera_fov_deg, cfg.image_size, cfg.big_cube_jitter) == (2, 20.0, 96, 0.0)
    with pytest.raises(ValueError, match="different cameras"):
        recorded_sim_config([a, c], 96)


def test_huber_probe_is_one_linear_map_robust_to_outlying_training_frames():
    """10 % of the training frames carry labels unrelated to the features (a lost cube): least squares is
    dragged by them, the Huber fit recovers the map; with clean data both fits agree."""
    rng = np.random.default_rng(0)
    w = rng.normal(size=(6, 3))
    x = np.c_[rng.normal(size=(2000, 5)), np.ones(2000)]
    y = x @ w + rng.normal(scale=0.01, size=(2000, 3))
    xt, yt = x[1500:], y[1500:]
    clean_ls = linear_probe(x[:1500], y[:1500], xt, yt)
    clean_huber = linear_probe(x[:1500], y[:1500], xt, yt, huber=True)
    assert abs(clean_ls["mean_error"] - clean_huber["mean_error"]) < 0.002
    bad = y[:1500].copy()
    lost = rng.random(1500) < 0.1
    bad[lost] = rng.normal(scale=5.0, size=(lost.sum(), 3))
    ls, hub = linear_probe(x[:1500], bad, xt, yt), linear_probe(x[:1500], bad, xt, yt, huber=True)
    assert hub["mean_error"] < 0.05 < ls["mean_error"], (hub, ls)
    assert min(hub["r2"]) > 0.99
