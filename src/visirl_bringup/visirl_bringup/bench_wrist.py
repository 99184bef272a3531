"""`./visirl bench wrist`: how well the wrist camera sees the cube (visirl_perception.wrist_cube): its yaw (mod 90 deg) and
its position, on held-out frames, against the simulator's poses (labels to measure only).

Frames: in each scene (seeds from --seed) the scripted expert drives the hand towards the cube for a random
0.2-1.5 s (its approach and descent), then the hand is turned about its axis by a random angle (uniform within
+-0.8 rad, so that the image does not show a cube already square to the fingers) and the wrist camera renders.
Reported per height band of the grasp frame above the cube: frames with an estimate (the whole cube in view),
and the yaw and position errors (median, 90th percentile).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

BANDS_M = (0.0, 0.08, 0.16, 0.24, 0.5)


def measure(seeds, turns_per_scene: int = 2, image_size: int = 32, rng_seed: int = 0, progress: bool = True) -> list[dict]:
    """One row per wrist frame: height (m), pixels, yaw error (deg, None: no estimate), position error (cm)."""
    import torch
    from tqdm import tqdm

    from visirl_description.cameras import WristCamera, world_yaw, wrap_quarter
    from visirl_perception.wrist_cube import centroid, image_angle
    from visirl_description.kinematics import PandaFK, frame_yaw
    from visirl_sim.config import SimConfig
    from visirl_sim.expert import ScriptedExpert
    from visirl_sim.panda_env import PandaPickPlaceEnv
    from visirl_bringup.evaluate import _yaw

    fk, cfg = PandaFK(), SimConfig(image_size=image_size, wrist_camera=True)
    cam = WristCamera.from_sim(cfg)
    rng = np.random.default_rng(rng_seed)
    rows = []
    with PandaPickPlaceEnv(cfg) as env:
        for seed in tqdm(list(seeds), desc="bench wrist", unit="scene", disable=not progress):
            obs = env.reset(int(seed))
            pv = env.privileged()
            expert = ScriptedExpert(cfg)
            expert.reset(obs.joint_position, pv.small_cube_pose, pv.big_cube_pose, int(seed))
            for _ in range(int(rng.integers(6, 45))):
                obs, _ = env.step(expert.act(obs.joint_position), render=False)
            base = obs.joint_position.copy()
            truth = env.privileged().small_cube_pose
            for turn in rng.uniform(-0.8, 0.8, turns_per_scene):
                q = base.copy()
                q[6] += turn
                env.client.resetJointState(env.robot, 6, float(q[6]))
                img = env.observe().wrist_rgb
                frame = fk.frame(torch.as_tensor(q, dtype=torch.float64)).numpy()
                height = float(frame[2, 3] - truth[2])
                angle, pixels = image_angle(img)
                uv, _ = centroid(img)
                row = {"seed": int(seed), "height_m": round(height, 4), "pixels": pixels, "yaw_error_deg": None,
                       "position_error_cm": None}
                if angle is not None and uv is not None:
                    yaw = world_yaw(angle, float(frame_yaw(frame)))
                    row["yaw_error_deg"] = round(math.degrees(abs(float(wrap_quarter(yaw - _yaw(truth[3:7]))))), 2)
                    xy = cam.ground_point(frame, uv, img.shape[0], cam.cube_plane)
                    if xy is not None:
                        row["position_error_cm"] = round(100 * float(np.linalg.norm(xy - truth[:2])), 3)
                rows.append(row)
            env.client.resetJointState(env.robot, 6, float(base[6]))
    return rows


def summarize(rows: list[dict]) -> dict:
    def stats(sel):
        yaw = [r["yaw_error_deg"] for r in sel if r["yaw_error_deg"] is not None]
        pos = [r["position_error_cm"] for r in sel if r["position_error_cm"] is not None]
        out = {"frames": len(sel), "with_estimate": len(yaw)}
        if yaw:
            out.update(yaw_deg_median=round(float(np.median(yaw)), 2), yaw_deg_p90=round(float(np.percentile(yaw, 90)), 2))
        if pos:
            out.update(position_cm_median=round(float(np.median(pos)), 2),
                       position_cm_p90=round(float(np.percentile(pos, 90)), 2))
        return out

    bands = {f"{100 * lo:.0f}-{100 * hi:.0f} cm": stats([r for r in rows if lo <= r["height_m"] < hi])
             for lo, hi in zip(BANDS_M[:-1], BANDS_M[1:])}
    return {"all": stats(rows), "by_height_above_cube": bands}


def add_parser(bench_verbs) -> None:
    p = bench_verbs.add_parser("wrist", help="the wrist camera's cube yaw and position on held-out frames",
                               description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", type=int, default=100, help="scenes (default %(default)s)")
    p.add_argument("--seed", type=int, default=26000, help="first scene seed (default %(default)s)")
    p.add_argument("--turns", type=int, default=2, help="wrist frames per scene (default %(default)s)")
    p.add_argument("--json", type=Path, help="write the rows and the summary here")
    p.set_defaults(func=cmd_bench_wrist)


def cmd_bench_wrist(args) -> int:
    if args.scenes < 1 or args.turns < 1:
        print("error: --scenes and --turns must be >= 1", file=sys.stderr)
        return 1
    rows = measure(range(args.seed, args.seed + args.scenes), args.turns)
    summary = summarize(rows)
    a = summary["all"]
    print(f"bench wrist: {a['with_estimate']}/{a['frames']} frames with the whole cube in view; yaw error median "
          f"{a.get('yaw_deg_median')} deg, p90 {a.get('yaw_deg_p90')} deg; position error median "
          f"{a.get('position_cm_median')} cm, p90 {a.get('position_cm_p90')} cm (seeds {args.seed}-"
          f"{args.seed + args.scenes - 1})")
    for band, s in summary["by_height_above_cube"].items():
        print(f"  hand {band} above the cube: {s}")
    if args.json:
        args.json.write_text(json.dumps({"summary": summary, "rows": rows}, indent=1))
    return 0
