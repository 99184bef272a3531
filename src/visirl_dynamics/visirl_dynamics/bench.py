"""`./visirl bench dynamics`: open-loop prediction errors on held-out episodes, beside "no change".

From every 5 Hz step of held-out episodes the model rolls out 1 and 10 steps open loop under the recorded
actions; errors are the mean Euclidean keypoint error (px, x/y of every keypoint) and the mean absolute
arm-joint error (rad), beside the no-change baseline (the state stays where it was). They are also split by
what the expert was doing at the window's start: moving freely, or grasping / carrying the cube (phases
close, lift, carry, lower). A PNG shows predicted against actual keypoint trajectories of one episode.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

GRASPED = ("close", "lift", "carry", "lower")


def window_errors(model, seqs, horizon: int) -> dict:
    """Per-window errors at step `horizon` for the model and for no-change, with the phase at the start; keypoint
    errors (keys *_px) in the model's `error_unit` (px of image keypoints, cm of 3D points)."""
    import torch

    from visirl_dynamics.data import make_windows

    rows = {"model_px": [], "none_px": [], "model_rad": [], "none_rad": [], "grasped": []}
    for s in seqs:
        if len(s) < horizon + 1:
            continue
        w = make_windows([s], horizon, model.cfg.state, model.cfg.actions)
        z, q, du = (torch.from_numpy(a) for a in (w.z, w.q, w.du))
        with torch.no_grad():
            zp, qp = model.rollout(z[:, 0], q[:, 1], q[:, 0], du)
        rows["model_px"] += model.keypoint_error(zp[:, -1], z[:, -1]).mean(-1).tolist()
        rows["none_px"] += model.keypoint_error(z[:, 0], z[:, -1]).mean(-1).tolist()
        rows["model_rad"] += (qp[:, -1, :7] - q[:, -1, :7]).abs().mean(-1).tolist()
        rows["none_rad"] += (q[:, 1, :7] - q[:, -1, :7]).abs().mean(-1).tolist()
        rows["grasped"] += [p in GRASPED for p in s.phase[: len(w)]]
    return {k: np.asarray(v) for k, v in rows.items()}


def summarize(rows: dict) -> dict:
    out = {}
    for name, mask in (("all", np.ones_like(rows["grasped"], bool)), ("free", ~rows["grasped"]),
                       ("grasped_carried", rows["grasped"])):
        if not mask.any():
            continue
        out[name] = {"windows": int(mask.sum()),
                     **{k: round(float(rows[k][mask].mean()), 4) for k in ("model_px", "none_px", "model_rad",
                                                                           "none_rad")}}
    return out


def plot_rollout(path: Path, model, seq, chunk: int = 10) -> Path:
    """Actual keypoints of one episode against 10-step open-loop predictions restarted every 10 steps."""
    import matplotlib
    import torch

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from visirl_dynamics.data import model_inputs

    z_np, du_np = model_inputs(seq, model.cfg.state, model.cfg.actions)
    z = torch.from_numpy(z_np.astype(np.float32))
    q = torch.from_numpy(seq.q.astype(np.float32))
    du = torch.from_numpy(du_np.astype(np.float32))
    k = z.shape[1]
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), dpi=110, sharex=True)
    colors = plt.cm.tab10(np.linspace(0, 1, 10))
    t_all = np.arange(len(seq))
    for j in range(k):
        for d, ax in enumerate(axes):
            ax.plot(t_all, z_np[:, j, d], color=colors[j % 10], lw=1.2)
    for start in range(0, len(seq) - 1, chunk):
        h = min(chunk, len(seq) - 1 - start)
        qp = q[start - 1] if start else q[0]
        with torch.no_grad():
            zp, _ = model.rollout(z[start:start + 1], q[start:start + 1], qp[None], du[None, start:start + h])
        for j in range(k):
            for d, ax in enumerate(axes):
                ax.plot(np.arange(start, start + h + 1), zp[0, :, j, d].numpy(), "--", color=colors[j % 10], lw=1)
    unit = "m, base frame" if model.cfg.state == "points" else "px"
    axes[0].set_ylabel(f"keypoint x ({unit})")
    axes[1].set_ylabel(f"keypoint y ({unit})")
    axes[1].set_xlabel("step (5 Hz)")
    axes[0].set_title(f"{seq.name}: actual (solid) vs {chunk}-step open-loop predictions (dashed)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


RESPONSE_SEEDS = tuple(range(9003, 9009))
"""Scenes of the action-response probe (never used for training: the pipeline's data start at seed 0)."""
RESPONSE_POSES = (0, 24, 48)
"""Control steps (30 Hz) the scripted expert drives the arm after it settled, before each probe: at rest at the
home pose, and moving on the approach (0.8 s and 1.6 s in)."""


def _probe_scenes(env, sim, seeds, poses):
    """The probe's starting points: for each scene and pose, the arm settled for 12 steps and then driven
    `pose` control steps by the scripted expert; yields (observation, joints 7 control steps earlier (a 5 Hz
    step's q_prev), the expert, a saved simulator state to restart from). The state is removed afterwards."""
    from visirl_sim.expert import ScriptedExpert

    for seed in seeds:
        for pose in poses:
            obs = env.reset(int(seed))
            for _ in range(12):
                obs, _ = env.step(env.last_command, render=False)
            pv = env.privileged()
            expert = ScriptedExpert(sim)
            expert.reset(obs.joint_position, pv.small_cube_pose, pv.big_cube_pose, int(seed))
            history = [obs.joint_position.copy()]
            for _ in range(pose):
                obs, _ = env.step(expert.act(obs.joint_position), render=False)
                history.append(obs.joint_position.copy())
            obs = env.observe()
            state = env.client.saveState()
            yield obs, history[max(len(history) - 7, 0)], expert, state
            env.client.removeState(state)


def _compare(real, pred) -> dict:
    """Responses (probes, K, D) of the simulator and the model: median total |dz| over the keypoints in each,
    the gain (the model's response projected on the simulator's, pooled) and the pooled cosine; per keypoint,
    the same gain and the simulator's median |dz| (a keypoint that hardly moves has an uninformative gain)."""
    dot, rr, pp = float((real * pred).sum()), float((real * real).sum()), float((pred * pred).sum())
    dot_k, rr_k = (real * pred).sum((0, 2)), (real * real).sum((0, 2))
    return {"sim": round(float(np.median(np.linalg.norm(real, axis=-1).sum(-1))), 4),
            "model": round(float(np.median(np.linalg.norm(pred, axis=-1).sum(-1))), 4),
            "gain": round(dot / max(rr, 1e-12), 2), "cosine": round(dot / (np.sqrt(rr * pp) + 1e-9), 2),
            "gain_per_keypoint": [round(float(d / max(r, 1e-12)), 2) for d, r in zip(dot_k, rr_k)],
            "sim_per_keypoint": [round(float(v), 4) for v in np.median(np.linalg.norm(real, axis=-1), axis=0)]}


def _rows(real_all, pred_all, poses, seeds, name, first) -> list[dict]:
    """One row per action dimension: _compare over all probes, and over the probes at rest where some move."""
    rest = np.tile(np.asarray(poses) == 0, len(seeds))  # probe order: seeds outer, poses inner
    rows = []
    for j in sorted(real_all):
        real, pred = np.stack(real_all[j]), np.stack(pred_all[j])  # (probes, K, D)
        row = {name: j + first, **_compare(real, pred)}
        if rest.any() and not rest.all():
            row["at_rest"] = _compare(real[rest], pred[rest])
        rows.append(row)
    return rows


def action_response(model, detector, seeds=RESPONSE_SEEDS, poses=RESPONSE_POSES, delta: float = 0.1,
                    image_size: int | None = None) -> dict:
    """How the keypoints answer a `delta` rad change of each arm joint's command, held over one 5 Hz step, in the
    simulator (finite differences through the detector: the command stepped against the command unchanged,
    from the same saved state) and in the model (the same two relative actions from the same keypoints, joints
    and last joints), at several scenes and poses (`RESPONSE_SEEDS` x `RESPONSE_POSES`, the arm at rest and
    moving). Per joint: the median over probes of the total |dz| over the keypoints (px) in each (sim_px,
    model_px); the *gain*, the model's response projected on the simulator's, pooled over probes (1 = the full
    size; a planner follows the model's response); and the pooled cosine."""
    import torch

    from visirl_perception.keypoint_net import images_to_tensor
    from visirl_perception.train import sim_config_for
    from visirl_sim.panda_env import PandaPickPlaceEnv

    def detect(rgb):
        with torch.no_grad():
            return detector(images_to_tensor(rgb))[0].numpy()

    t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)[None]  # noqa: E731
    sim = sim_config_for(detector)
    sim = sim.replace(image_size=image_size) if image_size else sim
    real_all = {j: [] for j in range(7)}
    pred_all = {j: [] for j in range(7)}
    with PandaPickPlaceEnv(sim) as env:
        for (obs, q_prev, expert, state), pose in zip(_probe_scenes(env, sim, seeds, poses), poses * len(seeds)):
            z0, q0 = detect(obs.rgb), obs.joint_position.copy()

            def run(cmds):
                env.client.restoreState(state)
                o = obs
                for k, c in enumerate(cmds):
                    o, _ = env.step(np.asarray(c) if c is not None else expert.act(o.joint_position),
                                    render=k == 5)
                    cmds[k] = o.last_command.copy()
                return detect(o.rgb)[:, :2]

            # the base: at rest, the measured joints held; moving, the expert's next six commands (what a
            # recorded 5 Hz step is: its action the last of them)
            base = [q0[:8].copy()] * 6 if pose == 0 else [None] * 6
            z_base = run(base)
            du0 = base[-1] - q0[:8]
            with torch.no_grad():
                m_base, _ = model.rollout(t(z0), t(q0), t(q_prev), t(du0)[:, None])
            for j in range(7):
                step = np.zeros(8)
                step[j] = delta
                real_all[j].append(run([c + step for c in base]) - z_base)
                du = du0.copy()
                du[j] += delta
                with torch.no_grad():
                    zz, _ = model.rollout(t(z0), t(q0), t(q_prev), t(du)[:, None])
                pred_all[j].append((zz[0, 1, :, :2] - m_base[0, 1, :, :2]).numpy())
    rows = _rows(real_all, pred_all, poses, seeds, "joint", 1)
    for row in rows:  # in px
        for part in (row, row.get("at_rest", {})):
            if part:
                part["sim_px"], part["model_px"] = round(part.pop("sim"), 2), round(part.pop("model"), 2)
    return {"delta_rad": delta, "seeds": [int(s) for s in seeds], "poses": [int(p) for p in poses], "joints": rows}


CARTESIAN_DIMENSIONS = ("dx", "dy", "dz", "dyaw", "grip")


def cartesian_response(model, detector, seeds=RESPONSE_SEEDS, poses=RESPONSE_POSES, delta: float = 0.25,
                       image_size: int | None = None) -> dict:
    """`action_response` for a model of 3D keypoints driven by end-effector actions (DynamicsConfig state
    "points", actions "cartesian"): each of the 5 action dimensions stepped by `delta` (0.25: a 2 cm step of the
    grasp frame, a 0.15 rad turn, 5 mm of finger opening) against the action unchanged, executed as the
    controllers execute it (the robot's IK, the command ramped over the 0.2 s step), the keypoints detected and
    lifted with the RGB-D camera's depth and calibration; in the model the same two actions from the same
    keypoints and joints. The base action: at rest, no motion and the fingers as commanded; moving, the
    demonstrator's action (ActionSpace.from_demo of the expert's command 6 steps on). Per dimension, in cm of
    the 3D points: sim, model (median total |dz|), gain (the model's response projected on the simulator's,
    pooled; 1 = full size) and cosine."""
    import torch

    from visirl_description.actions import ActionSpace, CommandRamp
    from visirl_description.panda import FINGER_OPEN
    from visirl_perception.keypoint_net import images_to_tensor
    from visirl_perception.keypoints_3d import lift_keypoints
    from visirl_perception.train import sim_config_for
    from visirl_sim.panda_env import PandaPickPlaceEnv

    sim = sim_config_for(detector, render_depth=True)
    sim = sim.replace(image_size=image_size) if image_size else sim
    camera = sim.scene_camera().pinhole(sim.image_size)

    def points(o):
        with torch.no_grad():
            kp = detector(images_to_tensor(o.rgb))[0].numpy()
        return lift_keypoints(kp, o.depth, camera)

    t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)[None]  # noqa: E731
    space = ActionSpace()
    real_all = {j: [] for j in range(5)}
    pred_all = {j: [] for j in range(5)}
    with PandaPickPlaceEnv(sim) as env:
        for (obs, q_prev, expert, state), pose in zip(_probe_scenes(env, sim, seeds, poses), poses * len(seeds)):
            z0, q0, c_prev = points(obs), obs.joint_position.copy(), obs.last_command.copy()
            if pose == 0:
                a0 = np.array([0.0, 0.0, 0.0, 0.0, c_prev[7] / FINGER_OPEN * 2.0 - 1.0])
            else:
                o = obs
                for _ in range(6):
                    o, _ = env.step(expert.act(o.joint_position), render=False)
                a0 = space.from_demo(q0, o.last_command)

            def run(a):
                env.client.restoreState(state)
                ramp = CommandRamp(6)  # ramped from the last command, as the controllers stream it
                ramp.reset(c_prev)
                ramp.decide(space.command(a, q0))
                o = obs
                for k in range(6):
                    o, _ = env.step(ramp.command(k), render=k == 5)
                return points(o)

            z_base = run(a0)
            with torch.no_grad():
                m_base, _ = model.rollout(t(z0), t(q0), t(q_prev), t(a0)[:, None])
            for j in range(5):
                a = a0.copy()
                a[j] = np.clip(a[j] + delta, -1.0, 1.0) if a[j] + delta <= 1.0 else a[j] - delta
                sign = 1.0 if a[j] > a0[j] else -1.0  # a step down where the action is at its bound
                real_all[j].append(sign * 100.0 * (run(a) - z_base))
                with torch.no_grad():
                    zz, _ = model.rollout(t(z0), t(q0), t(q_prev), t(a)[:, None])
                pred_all[j].append(sign * 100.0 * (zz[0, 1] - m_base[0, 1]).numpy())
    rows = _rows(real_all, pred_all, poses, seeds, "dimension", 0)
    for row in rows:
        row["dimension"] = CARTESIAN_DIMENSIONS[row["dimension"]]
    return {"delta": delta, "unit": "cm", "seeds": [int(s) for s in seeds], "poses": [int(p) for p in poses],
            "dimensions": rows}


def prediction_latency(model, repeats: int = 300) -> dict:
    import torch

    torch.set_num_threads(1)
    k = model.cfg.num_keypoints
    z, q, du = torch.zeros(1, k, 3), torch.zeros(1, 9), torch.zeros(1, model.action_dim)
    times = []
    with torch.no_grad():
        for i in range(repeats + 20):
            t0 = time.perf_counter()
            model(z, q, q, du)
            if i >= 20:
                times.append(time.perf_counter() - t0)
    return {"p50_us": round(1e6 * float(np.median(times)), 1), "p95_us": round(1e6 * float(np.percentile(times, 95)), 1)}


def add_bench_parser(bench_verbs) -> None:
    p = bench_verbs.add_parser("dynamics", help="open-loop prediction errors of the dynamics model",
                               description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, type=Path, help="dynamics checkpoint")
    p.add_argument("--keypoints", required=True, type=Path, help="keypoint checkpoint the model was trained with")
    p.add_argument("--test-data", nargs="+", required=True, type=Path,
                   help="held-out episode folders (seeds never used for training)")
    p.add_argument("--plot", type=Path, help="PNG of predicted vs actual keypoints (default: beside the checkpoint)")
    p.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    p.set_defaults(func=cmd_bench_dynamics)


def cmd_bench_dynamics(args) -> int:
    from visirl_dynamics.data import load_sequences
    from visirl_dynamics.train import load_dynamics
    from visirl_ros.bag import BagError

    try:
        model = load_dynamics(args.checkpoint)
        seqs = load_sequences(args.test_data, args.keypoints)
    except (ValueError, BagError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    k = seqs[0].z.shape[1]
    if k != model.cfg.num_keypoints:
        print(f"error: {args.keypoints} gives K={k} keypoints, {args.checkpoint} expects "
              f"K={model.cfg.num_keypoints}", file=sys.stderr)
        return 1
    from visirl_perception.train import load_detector

    detector = load_detector(args.keypoints)
    try:
        horizons = {h: summarize(window_errors(model, seqs, h)) for h in (1, 10)}
    except ValueError as exc:  # e.g. a model of 3D points on episodes without depth
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if model.cfg.actions == "cartesian":
        response = {"cartesian_response": cartesian_response(model, detector)}
    else:
        response = {"action_response": action_response(model, detector)}
    result = {"checkpoint": str(args.checkpoint), "episodes": len(seqs), "state": model.cfg.state,
              "actions": model.cfg.actions, "keypoint_unit": model.error_unit, "horizons": horizons,
              **response, "latency_1_thread": prediction_latency(model)}
    plot = args.plot or args.checkpoint.with_name(args.checkpoint.stem + "_rollout.png")
    plot_rollout(plot, model, max(seqs, key=len))
    result["plot"] = str(plot)
    print(format_report(result))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 0


def format_report(r: dict) -> str:
    unit = r.get("keypoint_unit", "px")
    lines = [f"dynamics: {r['checkpoint']} on {r['episodes']} held-out episodes (5 Hz, open loop, recorded actions"
             f"; {r.get('state', 'image')} keypoints, {r.get('actions', 'joint')} actions)",
             f"  {'horizon':8s} {'windows':>18s} {'keypoints ' + unit + ' (model / no change)':>34s} "
             f"{'arm joints rad (model / no change)':>36s}"]
    for h, parts in r["horizons"].items():
        for name, v in parts.items():
            lines.append(f"  {h:<3d} {name:16s} {v['windows']:>7d} {v['model_px']:>19.3f} / {v['none_px']:<12.3f}"
                         f" {v['model_rad']:>20.4f} / {v['none_rad']:<.4f}")
    if "cartesian_response" in r:
        c = r["cartesian_response"]
        lines.append(f"  3D keypoint response to a {c['delta']} step of each action dimension, {len(c['seeds'])} "
                     f"scenes x {len(c['poses'])} poses (median sum |dz| cm sim / model, gain, cosine):")
        for key, title in (("", "all:    "), ("at_rest", "at rest:")):
            rows = [x.get(key, {}) if key else x for x in c["dimensions"]]
            if all(rows):
                lines.append(f"    {title} " + "  ".join(f"{x['dimension']} {v['sim']:.2f}/{v['model']:.2f} gain "
                                                       f"{v['gain']:.2f} ({v['cosine']:+.2f})"
                                                       for x, v in zip(c["dimensions"], rows)))
        lines.append("    per keypoint (all probes), gain with the simulator's median |dz| cm in brackets:")
        for x in c["dimensions"]:
            if "gain_per_keypoint" in x:
                lines.append(f"      {x['dimension']:5s} " + "  ".join(
                    f"k{k} {g:+.2f} ({m:.2f})" for k, (g, m) in enumerate(zip(x["gain_per_keypoint"],
                                                                            x["sim_per_keypoint"]))))
        return "\n".join(lines + _tail(r))
    a = r["action_response"]
    lines.append(f"  keypoint response to a {a['delta_rad']} rad step of each arm joint, {len(a['seeds'])} scenes x "
                 f"{len(a['poses'])} poses (median sum |dz| px sim / model, gain = the model's share, cosine):")
    lines.append("    all:     " + "  ".join(f"j{x['joint']} {x['sim_px']}/{x['model_px']} gain {x['gain']:.2f} ({x['cosine']:+.2f})"
                                           for x in a["joints"]))
    if "at_rest" in a["joints"][0]:
        lines.append("    at rest: " + "  ".join(f"j{x['joint']} {x['at_rest']['sim_px']}/{x['at_rest']['model_px']} gain "
                                               f"{x['at_rest']['gain']:.2f} ({x['at_rest']['cosine']:+.2f})"
                                               for x in a["joints"]))
    return "\n".join(lines + _tail(r))


def _tail(r: dict) -> list[str]:
    lat = r["latency_1_thread"]
    return [f"  one prediction (batch 1, 1 thread): p50 {lat['p50_us']} us, p95 {lat['p95_us']} us",
            f"  plot: {r['plot']}"]
