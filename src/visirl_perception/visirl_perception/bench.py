"""`./visirl bench keypoints`: keypoint quality on held-out episodes, detector speed, node latency.

Quality (labels used only to measure): (a) a linear probe (ridge least squares) from the K keypoints to
privileged state: small-cube position, gripper position, finger opening; R^2 and mean error, fitted on
the probe-training episodes and scored on held-out ones; the same linear probe fitted with a Huber loss
(robust to the ~5 % of training frames where the cube keypoint is lost, mostly hidden by the hand at the
grasp, and which drag a least-squares fit), scored on the same held-out frames, all of them; (b) jitter: std (px) of each keypoint on a static
scene under camera noise; (c) which keypoints follow which object: mean distance (px) of each keypoint to
the image projection of the small cube, the big cube, the gripper (grasp point) and each arm link (from the
recorded joints by forward kinematics), in the keypoint's own view.
With two camera views (data recorded with --camera-views 2, a detector trained with --views 2) the labels
are projected into each view with the cameras in the data's episodes.yaml, and the reference probe from the
true projections uses both views: two views fix a 3D point, one cannot once the cube is lifted.
Speed: detector frames/s at batch 1 on 1 and 2 threads; image -> keypoints latency through keypoint_node
in its own process (p50/p95).
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

OBJECTS = ("small_cube", "big_cube", "gripper")  # + the arm's links (visirl_sim.robot.ARM_LINKS)


def _features(kp: np.ndarray, quadratic: bool = False) -> np.ndarray:
    """(N, K, 3) -> probe features: x, y, intensity of every keypoint (+ products of the x, y pairs of each
    keypoint and their squares when quadratic: a per-keypoint camera calibration), and a bias."""
    parts = [kp.reshape(len(kp), -1)]
    if quadratic:
        x, y = kp[..., 0] / 64.0, kp[..., 1] / 64.0
        parts += [x * x, y * y, x * y]
    return np.concatenate(parts + [np.ones((len(kp), 1))], axis=1)


HUBER_K = 1.345
"""Huber threshold in robust scale units (1.4826 x the median residual norm): the usual 95 %-efficiency one."""


def linear_probe(train_x, train_y, test_x, test_y, ridge: float = 1e-3, huber: bool = False,
                 iterations: int = 30) -> dict:
    """Ridge fit train -> R^2 per output column and mean Euclidean error on test. huber: fit by iteratively
    reweighted least squares under a Huber loss on each frame's residual norm (frames with residuals above
    HUBER_K robust scales weigh HUBER_K x scale / residual), still one linear map; test frames are all scored."""
    mu, sd = train_x.mean(0), train_x.std(0) + 1e-8
    sd[-1], mu[-1] = 1.0, 0.0
    a, b = (train_x - mu) / sd, (test_x - mu) / sd
    weights = np.ones(len(a))
    for _ in range(iterations if huber else 1):
        aw = a * weights[:, None]
        w = np.linalg.solve(a.T @ aw + ridge * weights.sum() * np.eye(a.shape[1]), aw.T @ train_y)
        res = np.linalg.norm(a @ w - train_y, axis=1)
        scale = 1.4826 * np.median(res)
        weights = np.minimum(1.0, HUBER_K * scale / np.maximum(res, 1e-12))
    pred = b @ w
    ss_res = ((test_y - pred) ** 2).sum(0)
    ss_tot = ((test_y - test_y.mean(0)) ** 2).sum(0)
    r2 = 1 - ss_res / np.maximum(ss_tot, 1e-12)
    err = np.linalg.norm(test_y - pred, axis=1) if test_y.shape[1] > 1 else np.abs(test_y - pred)[:, 0]
    return {"r2": [round(float(v), 4) for v in r2], "mean_error": float(err.mean()), "median_error": float(np.median(err))}


def link_pixels(ep, cfg, view: int, kin) -> np.ndarray:
    """(T, L, 2) image projections of the Panda's links (visirl_sim.robot.ARM_LINKS, from the recorded
    joints by forward kinematics) in camera `view`."""
    from visirl_sim.panda_env import project_points

    pts = np.stack([kin.link_positions(q) for q in ep.joint_position])  # (T, L, 3)
    return project_points(cfg, pts.reshape(-1, 3), view).reshape(len(ep), -1, 2)


def object_pixels(ep, cfg, view: int) -> np.ndarray:
    """(T, 3, 2) image projections of the small cube, big cube and gripper in camera `view` of the
    side-by-side image (view 0: as recorded; the others from the recorded positions and cfg's cameras)."""
    if view == 0:
        return ep.pixels
    from visirl_sim.panda_env import project_points

    pts = np.stack([ep.small_cube[:, :3], ep.big_cube[:, :3], ep.gripper[:, :3]], axis=1)  # (T, 3, 3)
    return project_points(cfg, pts.reshape(-1, 3), view).reshape(len(ep), 3, 2)


def recorded_sim_config(folders, image_size: int):
    """A SimConfig with the cameras the episodes of `folders` were recorded with (the camera_* fields of
    their episodes.yaml's `sim` overrides); ValueError if the folders' cameras differ."""
    from visirl_sim.config import SimConfig
    from visirl_sim.record import recorded_cameras

    return SimConfig.from_mapping({**recorded_cameras(folders), "image_size": image_size})


def stack(eps, fn) -> np.ndarray:
    """fn(episode) of every episode, concatenated along the frames."""
    return np.concatenate([fn(e) for e in eps])


def quality(detector, train_eps, test_eps, sim=None) -> dict:
    """sim: the SimConfig the episodes were recorded with (its cameras project the labels into each view);
    default: the cameras the detector was trained on."""
    from visirl_perception.keypoint_net import detect_all
    from visirl_perception.train import sim_config_for

    sim = sim or sim_config_for(detector)
    views = range(detector.cfg.views)

    kp_train = detect_all(detector, stack(train_eps, lambda e: e.images))
    kp_test = detect_all(detector, stack(test_eps, lambda e: e.images))
    targets = (("small_cube_position", lambda e: e.small_cube[:, :3]),
               ("gripper_position", lambda e: e.gripper[:, :3]),
               ("finger_opening", lambda e: e.finger_opening[:, None]))
    out = {"frames_probe_train": len(kp_train), "frames_test": len(kp_test)}
    on_ground = stack(test_eps, lambda e: e.small_cube[:, 2] < 0.03)
    on_ground_train = stack(train_eps, lambda e: e.small_cube[:, 2] < 0.03)
    for probe, quadratic, huber in (("linear", False, False), ("linear_huber", False, True),
                                    ("quadratic", True, False)):
        xtr, xte = _features(kp_train, quadratic), _features(kp_test, quadratic)
        res_all = {}
        for name, fn in targets:
            ytr, yte = stack(train_eps, fn), stack(test_eps, fn)
            res = linear_probe(xtr, ytr, xte, yte, huber=huber)
            res_all[name] = {"r2": res["r2"], "mean_error_cm": round(res["mean_error"] * 100, 2),
                             "median_error_cm": round(res["median_error"] * 100, 2)}
        # The small cube while it lies on the ground (before the grasp), scored separately: with the
        # all-frames probe, and with a probe fitted on ground frames only (what a grasp needs to know).
        ytr_c, yte_c = stack(train_eps, targets[0][1]), stack(test_eps, targets[0][1])
        ground = linear_probe(xtr, ytr_c, xte[on_ground], yte_c[on_ground], huber=huber)
        res_all["small_cube_on_ground_error_cm"] = round(ground["mean_error"] * 100, 2)
        fit_ground = linear_probe(xtr[on_ground_train], ytr_c[on_ground_train][:, :2], xte[on_ground],
                                  yte_c[on_ground][:, :2], huber=huber)
        res_all["small_cube_on_ground_fitted_there"] = {"r2_xy": fit_ground["r2"],
                                                        "mean_error_cm": round(fit_ground["mean_error"] * 100, 2)}
        out[probe] = res_all
    # Ceiling: the same probe from the TRUE image projections of the object in every view (a perfect keypoint
    # on it in each).
    ceiling = {}
    for name, j, fn in (("small_cube_position", 0, targets[0][1]), ("gripper_position", 2, targets[1][1])):
        def true_px(eps, j=j):
            return np.concatenate([stack(eps, lambda e: object_pixels(e, sim, v)[:, j]) for v in views]
                                  + [np.ones((sum(len(e) for e in eps), 1))], axis=1)
        res = linear_probe(true_px(train_eps), stack(train_eps, fn), true_px(test_eps), stack(test_eps, fn))
        ceiling[name] = {"r2": res["r2"], "mean_error_cm": round(res["mean_error"] * 100, 2)}
    out["true_pixel_probe"] = ceiling
    if detector.cfg.views == 1 and all(e.depth is not None for e in (*train_eps, *test_eps)):
        out["probe_3d"] = quality_3d(kp_train, kp_test, train_eps, test_eps, sim)
    # Which keypoint follows which object: mean pixel distance to each object's projection in the keypoint's
    # own view; the arm's objects are its links (from the recorded joints by forward kinematics).
    from visirl_description.panda import ARM_LINK_NAMES
    from visirl_sim.robot import PandaKinematics

    kin = PandaKinematics()
    try:
        names = list(OBJECTS) + [f"arm:{n}" for n in ARM_LINK_NAMES]
        targets = {v: stack(test_eps, lambda e, v=v: np.concatenate([object_pixels(e, sim, v),
                                                                     link_pixels(e, sim, v, kin)], axis=1))
                   for v in views}  # view -> (N, 3 + L, 2)
    finally:
        kin.close()
    per_view = detector.cfg.keypoints_per_view
    assignment = []
    for k in range(kp_test.shape[1]):
        pix = targets[k // per_view]
        dist = np.linalg.norm(kp_test[:, k, None, :2] - pix, axis=-1).mean(axis=0)  # (3 + L,)
        j = int(np.argmin(dist))
        assignment.append({"keypoint": k, "view": k // per_view, "nearest": names[j],
                           "mean_px": round(float(dist[j]), 2), "follows": bool(dist[j] < 4.0)})
    out["keypoint_objects"] = assignment
    out["objects_followed"] = {o: [a["keypoint"] for a in assignment if a["follows"]
                                   and a["nearest"].split(":")[0] == o] for o in (*OBJECTS, "arm")}
    out["arm_links_followed"] = sorted({a["nearest"][4:] for a in assignment
                                        if a["follows"] and a["nearest"].startswith("arm:")})
    return out


def _features_3d(points: np.ndarray, kp: np.ndarray) -> np.ndarray:
    """(N, K, 3) base-frame keypoints and their (N, K, 3) image keypoints -> probe features: x, y, z (m) and
    the intensity of every keypoint, and a bias; a keypoint without a depth reading (NaN) reads 0."""
    pts = np.nan_to_num(points.reshape(len(points), -1), nan=0.0)
    return np.concatenate([pts, kp[..., 2], np.ones((len(points), 1))], axis=1)


def quality_3d(kp_train, kp_test, train_eps, test_eps, sim) -> dict:
    """The image keypoints lifted to 3D with the recorded depth and the camera's calibration
    (visirl_perception.keypoints_3d), then the same linear probes to the small cube's and the grasp point's
    positions (least squares and Huber); the reference lifts the TRUE projection of each object's centre (plus
    the median offset from the surface to the centre on the training frames)."""
    from visirl_perception.keypoints_3d import lift_keypoints

    camera = sim.scene_camera().pinhole(sim.image_size)

    depth_train, depth_test = stack(train_eps, lambda e: e.depth), stack(test_eps, lambda e: e.depth)
    p_train, p_test = lift_keypoints(kp_train, depth_train, camera), lift_keypoints(kp_test, depth_test, camera)
    xtr, xte = _features_3d(p_train, kp_train), _features_3d(p_test, kp_test)
    out = {"frames_without_depth_at_a_keypoint": int(np.isnan(p_test).any(axis=(1, 2)).sum())}
    for name, j, fn in (("small_cube_position", 0, lambda e: e.small_cube[:, :3]),
                        ("gripper_position", 2, lambda e: e.gripper[:, :3])):
        ytr, yte = stack(train_eps, fn), stack(test_eps, fn)
        row = {}
        for probe, huber in (("linear", False), ("linear_huber", True)):
            res = linear_probe(xtr, ytr, xte, yte, huber=huber)
            row[probe] = {"r2": res["r2"], "mean_error_cm": round(res["mean_error"] * 100, 2),
                          "median_error_cm": round(res["median_error"] * 100, 2)}
        true_tr = camera.backproject(stack(train_eps, lambda e: e.pixels[:, j]),
                                     lift_depth_at(depth_train, stack(train_eps, lambda e: e.pixels[:, j])))
        true_te = camera.backproject(stack(test_eps, lambda e: e.pixels[:, j]),
                                     lift_depth_at(depth_test, stack(test_eps, lambda e: e.pixels[:, j])))
        # The single keypoint that follows the object best in 3D (chosen on the probe's training frames), plus
        # its median offset: how well one keypoint locates it, on the ground and lifted (cube) separately.
        offsets = np.nanmedian(ytr[:, None] - p_train, axis=0)  # (K, 3)
        train_err = np.nanmedian(np.linalg.norm(p_train + offsets - ytr[:, None], axis=-1), axis=0)
        k = int(np.nanargmin(train_err))
        err = np.linalg.norm(p_test[:, k] + offsets[k] - yte, axis=1)
        ground = stack(test_eps, lambda e: e.small_cube[:, 2] < 0.03)
        row["best_keypoint"] = {"keypoint": k, "median_error_cm": round(float(np.nanmedian(err)) * 100, 2),
                                "cube_on_ground_median_cm": round(float(np.nanmedian(err[ground])) * 100, 2),
                                "cube_lifted_median_cm": round(float(np.nanmedian(err[~ground])) * 100, 2)
                                if (~ground).any() else None}
        # The lifted point lies on the object's surface, not at its centre: the training frames' median offset
        # is added (a fitted linear map would extrapolate from the few positions of a small training set).
        offset = np.nanmedian(ytr - true_tr, axis=0)
        err = np.linalg.norm(true_te + offset - yte, axis=1)
        row["true_pixel_with_depth"] = {"mean_error_cm": round(float(np.nanmean(err)) * 100, 2),
                                        "median_error_cm": round(float(np.nanmedian(err)) * 100, 2)}
        out[name] = row
    return out


def lift_depth_at(depth: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(N, H, W) depth images and one pixel (N, 2) per frame -> (N,) depth there (keypoints_3d.sample_depth)."""
    from visirl_perception.keypoints_3d import sample_depth

    return sample_depth(depth, np.asarray(uv)[:, None, :])[:, 0]


def jitter(detector, sim, noise_levels: int = 2, frames: int = 30, seed: int = 0) -> dict:
    """Std (px) of each keypoint over frames of a static scene with Gaussian pixel noise (std 2 levels)."""
    from visirl_perception.keypoint_net import detect_all
    from visirl_sim.panda_env import PandaPickPlaceEnv

    rng = np.random.default_rng(seed)
    with PandaPickPlaceEnv(sim) as env:
        frame = env.reset(seed).rgb.astype(np.float32)
    noisy = np.clip(frame[None] + rng.normal(0, noise_levels, (frames, *frame.shape)), 0, 255).astype(np.uint8)
    kp = detect_all(detector, noisy)
    std = np.linalg.norm(kp[:, :, :2].std(axis=0), axis=-1)
    return {"noise_std_levels": noise_levels, "per_keypoint_px": [round(float(v), 3) for v in std],
            "mean_px": round(float(std.mean()), 3), "max_px": round(float(std.max()), 3)}


def detector_speed(detector, image_size: int) -> dict:
    import torch

    torch.set_grad_enabled(False)
    x = torch.rand(1, 3, image_size, detector.cfg.image_width)
    out = {}
    old = torch.get_num_threads()
    for threads in (1, 2):
        torch.set_num_threads(threads)
        for _ in range(30):
            detector(x)
        rates = []
        for _ in range(3):
            t0 = time.perf_counter()
            for _ in range(300):
                detector(x)
            rates.append(300 / (time.perf_counter() - t0))
        out[f"frames_per_s_{threads}_thread"] = round(statistics.median(rates))
    torch.set_num_threads(old)
    return out


def node_latency(checkpoint: Path, sim, count: int = 300, threads: int = 1, depth: bool = False) -> dict:
    """keypoint_node in its own process; this process publishes 30 Hz images and times the keypoints. depth: the
    RGB-D node (use_depth) with each image's depth image, and the camera's CameraInfo and /tf_static latched; the
    latency is then to keypoints that carry their 3D points."""
    import dataclasses

    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, Image
    from tf2_msgs.msg import TFMessage

    from visirl_msgs.msg import Keypoints
    from visirl_sim.messages import camera_info_msg, camera_transforms
    from visirl_sim.panda_env import PandaPickPlaceEnv
    from visirl_ros.convert import depth_to_image_msg, rgb_to_image_msg, stamp_to_ns
    from visirl_ros.processes import check_alive, executable, launched
    from visirl_ros.ros_args import ros_args
    from visirl_ros.ros_env import claimed_domain
    from visirl_ros.node import private_node, spin_until

    sim = dataclasses.replace(sim, render_depth=depth)
    with PandaPickPlaceEnv(sim) as env:
        frames = [(o.rgb, o.depth) for o in (env.reset(s) for s in range(10))]
    latencies: list[float] = []
    sent: dict[int, int] = {}

    without_points = [0]

    def on_kp(msg: Keypoints) -> None:
        t = sent.pop(stamp_to_ns(msg.header.stamp), None)
        if t is not None and depth and not len(msg.points):
            without_points[0] += 1
        elif t is not None:
            latencies.append((time.perf_counter_ns() - t) / 1e6)

    command = [executable("visirl_perception", "keypoint_node"),
               *ros_args({"checkpoint": str(checkpoint), "threads": threads, "use_depth": depth})]
    with claimed_domain() as domain, launched([command], dict(os.environ, ROS_DOMAIN_ID=str(domain))) as procs, \
            private_node("_visirl_latency_probe", domain) as (node, ex):
        node.create_subscription(Keypoints, "/keypoints", on_kp, 10)
        pub = node.create_publisher(Image, "/camera/image_raw", qos_profile_sensor_data)
        pub_depth = node.create_publisher(Image, "/camera/depth/image_raw", qos_profile_sensor_data)
        if depth:
            latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
            info = camera_info_msg(sim, "camera")
            node.create_publisher(CameraInfo, "/camera/camera_info", latched).publish(info)
            node.create_publisher(TFMessage, "/tf_static", latched).publish(
                TFMessage(transforms=camera_transforms(sim, "camera", info.header.stamp)))
        if not spin_until(ex, lambda: check_alive(procs) and pub.get_subscription_count() > 0
                          and (not depth or pub_depth.get_subscription_count() > 0)
                          and node.count_publishers("/keypoints") > 0, 30.0):
            raise RuntimeError("keypoint_node did not come up within 30 s")
        msgs = [(rgb_to_image_msg(f), depth_to_image_msg(d) if depth else None) for f, d in frames]
        next_t = time.monotonic()
        for i in range(count + 30):
            msg, depth_msg = msgs[i % len(msgs)]
            msg.header.stamp.sec, msg.header.stamp.nanosec = i, 0
            msg.header.frame_id = "camera"
            if i >= 30:  # the first second warms up
                sent[i * 1_000_000_000] = time.perf_counter_ns()
            pub.publish(msg)
            if depth_msg is not None:
                depth_msg.header = msg.header
                pub_depth.publish(depth_msg)
            next_t += 1 / 30
            spin_until(ex, lambda t=next_t: time.monotonic() >= t, 1.0, step=0.002)
        spin_until(ex, lambda: not sent, 1.0)
    arr = np.asarray(latencies)
    if not len(arr):
        raise RuntimeError(f"keypoint_node answered none of {count} frames with keypoints"
                           + (f" carrying 3D points ({without_points[0]} without)" if depth else ""))
    return {"threads": threads, "depth": depth, "received": len(arr), "sent": count,
            "without_points": without_points[0], "p50_ms": round(float(np.percentile(arr, 50)), 2),
            "p95_ms": round(float(np.percentile(arr, 95)), 2), "max_ms": round(float(arr.max()), 2)}


def train_step_speed(model_cfg, batch_size: int = 16, threads: int = 2, steps: int = 20, rounds: int = 3,
                     seed: int = 0) -> list[dict]:
    """Seconds per training step of the keypoint autoencoder in each layout / precision, measured side by side:
    the cases take turns (`rounds` times `steps` steps each, after warm-up steps) and the median is reported."""
    import time

    import torch

    from visirl_perception.keypoint_net import Transporter
    from visirl_compute import precision as prec

    torch.set_num_threads(threads)
    cases = [("fp32", "contiguous"), ("fp32", "channels_last"), ("bf16", "channels_last")]
    g = torch.Generator().manual_seed(seed)
    shape = (batch_size, 3, model_cfg.image_size, model_cfg.image_width)
    src, tgt = torch.rand(shape, generator=g), torch.rand(shape, generator=g)
    runs = {}
    for precision, layout in cases:
        torch.manual_seed(seed)
        fmt = torch.channels_last if layout == "channels_last" else torch.contiguous_format
        model = Transporter(model_cfg).to(memory_format=fmt)
        optim = torch.optim.Adam(model.parameters(), lr=1e-3)
        runs[(precision, layout)] = (model, optim, src.contiguous(memory_format=fmt), tgt.contiguous(memory_format=fmt))

    def step(key):
        model, optim, s, t = runs[key]
        with prec.autocast(key[0]):
            loss, _ = model.loss(s, t)
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()

    times = {key: [] for key in runs}
    for key in runs:
        for _ in range(3):
            step(key)
    for _ in range(rounds):
        for key in runs:
            t0 = time.perf_counter()
            for _ in range(steps):
                step(key)
            times[key].append((time.perf_counter() - t0) / steps)
    base = float(np.median(times[cases[0]]))
    return [{"precision": p, "layout": lay, "s_per_step": round(float(np.median(times[(p, lay)])), 4),
             "speedup": round(base / float(np.median(times[(p, lay)])), 2)} for p, lay in cases]


def add_bench_parser(bench_verbs) -> None:
    q = bench_verbs.add_parser("precision", help="keypoint training step: float32 vs bfloat16, NCHW vs channels-last",
                               description="Seconds per keypoint-autoencoder training step (the pipeline's model, "
                               "batch 16) in float32 NCHW, float32 channels-last and bfloat16 autocast channels-last, "
                               "side by side; and what precision 'auto' picks on this CPU.")
    q.add_argument("--threads", type=int, default=2, help="torch threads (default %(default)s)")
    q.add_argument("--image-size", type=int, default=96, help="image side in px (default %(default)s)")
    q.add_argument("--steps", type=int, default=20, help="steps per round (default %(default)s)")
    q.add_argument("--rounds", type=int, default=3, help="rounds, the cases taking turns (default %(default)s)")
    q.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    q.set_defaults(func=cmd_bench_precision)
    p = bench_verbs.add_parser("keypoints", help="keypoint quality on held-out episodes, speed, node latency",
                               description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, type=Path, help="keypoint checkpoint")
    p.add_argument("--probe-data", nargs="+", required=True, type=Path,
                   help="episode folders to fit the linear probe on (e.g. the training data)")
    p.add_argument("--test-data", nargs="+", required=True, type=Path,
                   help="held-out episode folders (seeds never used for training)")
    p.add_argument("--node-threads", type=int, default=1,
                   help="keypoint_node's torch threads for the latency figure (default %(default)s)")
    p.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    p.set_defaults(func=cmd_bench_keypoints)


def cmd_bench_keypoints(args) -> int:
    from visirl_perception.train import load_detector
    from visirl_sim.dataset import load_dataset
    from visirl_ros.bag import BagError

    try:
        detector = load_detector(args.checkpoint)
        probe = [e for d in args.probe_data for e in load_dataset(d, rate_hz=5)]
        test = [e for d in args.test_data for e in load_dataset(d, rate_hz=5)]
        sim = recorded_sim_config([*args.probe_data, *args.test_data], detector.cfg.image_size)
        if sim.camera_views != detector.cfg.views:
            raise ValueError(f"the data has {sim.camera_views} camera view(s), the detector reads {detector.cfg.views}")
    except (ValueError, BagError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    size = detector.cfg.image_size
    result = {"checkpoint": str(args.checkpoint), "num_keypoints": detector.cfg.num_keypoints, "image_size": size,
              "views": detector.cfg.views, "cameras": [list(map(list, c)) for c in sim.cameras()],
              "camera_fov_deg": sim.camera_fov_deg, "quality": quality(detector, probe, test, sim),
              "jitter": jitter(detector, sim), "speed": detector_speed(detector, size),
              "node_latency": node_latency(args.checkpoint, sim, threads=args.node_threads)}
    if "probe_3d" in result["quality"]:
        result["node_latency_3d"] = node_latency(args.checkpoint, sim, threads=args.node_threads, depth=True)
    print(format_report(result))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 0


def cmd_bench_precision(args) -> int:
    from visirl_perception.config import KeypointConfig
    from visirl_compute import precision as prec

    cfg = KeypointConfig(num_keypoints=10, image_size=args.image_size)
    rows = train_step_speed(cfg, threads=args.threads, steps=args.steps, rounds=args.rounds)
    flags = sorted(prec.cpu_flags() & set(prec.BF16_FLAGS))
    print(f"keypoint training step, {args.image_size}px, batch 16, {args.threads} threads; CPU bfloat16 "
          f"instructions: {', '.join(flags) or 'none'}; precision auto = {prec.resolve('auto')}")
    for r in rows:
        print(f"  {r['precision']:5s} {r['layout']:14s} {r['s_per_step']:.3f} s/step   {r['speedup']:.2f}x")
    if args.json:
        args.json.write_text(json.dumps({"threads": args.threads, "image_size": args.image_size, "flags": flags,
                                         "auto": prec.resolve("auto"), "rows": rows}, indent=2))
    return 0


def format_report(r: dict) -> str:
    q, j, s, n = r["quality"], r["jitter"], r["speed"], r["node_latency"]
    lines = [f"keypoints: K={r['num_keypoints']}, {r.get('views', 1)} view(s) of {r['image_size']}px, probe fitted on "
             f"{q['frames_probe_train']} "
             f"frames, scored on {q['frames_test']} held-out frames (5 Hz)"]
    titles = {"linear": "linear probe (least squares)",
              "linear_huber": "linear probe, Huber fit (same map, robust fit; all held-out frames scored)",
              "quadratic": "quadratic probe (least squares)"}
    for probe in ("linear", "linear_huber", "quadratic"):
        if probe not in q:
            continue
        lines.append(f"  {titles[probe]}:")
        for name in ("small_cube_position", "gripper_position", "finger_opening"):
            v = q[probe][name]
            target = ""
            if probe != "quadratic" and name != "finger_opening":
                met = min(v["r2"]) >= 0.95 and v["mean_error_cm"] <= 1.0
                target = f"   target R^2 >= 0.95 and <= 1 cm: {'met' if met else 'not met'}"
            lines.append(f"    {name:22s} R^2 {' / '.join(f'{x:.3f}' for x in v['r2'])}   "
                         f"error mean {v['mean_error_cm']} cm, median {v['median_error_cm']} cm{target}")
        g = q[probe]["small_cube_on_ground_fitted_there"]
        lines.append(f"    small cube on the ground (before the grasp): mean error "
                     f"{q[probe]['small_cube_on_ground_error_cm']} cm; probe fitted on ground frames: "
                     f"{g['mean_error_cm']} cm, R^2 xy {' / '.join(f'{x:.3f}' for x in g['r2_xy'])}")
    if "probe_3d" in q:
        p3 = q["probe_3d"]
        lines.append("  3D keypoints (image keypoints lifted with the depth image and the camera's calibration), "
                     "linear probe from their base-frame positions:")
        for name, target in (("small_cube_position", 0.5), ("gripper_position", 1.0)):
            v = p3[name]
            met = v["linear_huber"]["median_error_cm"] <= target
            lines.append(f"    {name:22s} median {v['linear']['median_error_cm']} cm (least squares), "
                         f"{v['linear_huber']['median_error_cm']} cm (Huber; mean {v['linear_huber']['mean_error_cm']} cm, "
                         f"R^2 {' / '.join(f'{x:.3f}' for x in v['linear_huber']['r2'])})   target median <= {target} cm: "
                         f"{'met' if met else 'not met'}; the true projection with depth: "
                         f"{v['true_pixel_with_depth']['median_error_cm']} cm")
            b = v["best_keypoint"]
            lines.append(f"      best single keypoint ({b['keypoint']}, + its offset): median {b['median_error_cm']} cm; "
                         f"cube on the ground {b['cube_on_ground_median_cm']} cm, lifted {b['cube_lifted_median_cm']} cm")
    c = q["true_pixel_probe"]
    lines.append(f"  reference, linear probe from the TRUE projections in each view (a perfect keypoint): small cube "
                 f"{c['small_cube_position']['mean_error_cm']} cm (R^2 {' / '.join(f'{x:.3f}' for x in c['small_cube_position']['r2'])}), "
                 f"gripper {c['gripper_position']['mean_error_cm']} cm")
    followed = ", ".join(f"{o}: {ks or 'none'}" for o, ks in q["objects_followed"].items())
    lines.append(f"  keypoints following objects (< 4 px on average; gripper = the grasp point between the "
                 f"fingertips): {followed}; arm links followed: {', '.join(q.get('arm_links_followed', [])) or 'none'}")
    lines.append(f"  jitter on a static scene (pixel noise std {j['noise_std_levels']}): mean {j['mean_px']} px, "
                 f"max {j['max_px']} px")
    lines.append(f"  detector frames/s at batch 1: {s['frames_per_s_1_thread']} (1 thread), "
                 f"{s['frames_per_s_2_thread']} (2 threads)")
    lines.append(f"  image -> keypoints through keypoint_node (2 processes, node threads {n.get('threads', 1)}): "
                 f"p50 {n['p50_ms']} ms, p95 {n['p95_ms']} ms "
                 f"({n['received']}/{n['sent']} received)")
    if "node_latency_3d" in r:
        n3 = r["node_latency_3d"]
        lines.append(f"  image + depth -> 3D keypoints through keypoint_node (use_depth, node threads {n3['threads']}): "
                     f"p50 {n3['p50_ms']} ms, p95 {n3['p95_ms']} ms ({n3['received']}/{n3['sent']} with their "
                     f"points)   target p95 <= 15 ms: {'met' if n3['p95_ms'] <= 15 else 'not met'}")
    return "\n".join(lines)
