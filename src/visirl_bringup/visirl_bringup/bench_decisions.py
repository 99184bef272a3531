"""`./visirl bench decisions`: the decision time of MPC policies side by side, on one thread, on the same scenes.

A decision is what a policy does every 0.2 s from a camera image: the detector, the lift into 3D where the policy
decides from 3D keypoints, and the plan (KeypointPolicy.plan_ms; the simulator's rendering is not in it). Each
scene is run by every policy in turn before the next scene (interleaved, so that a change in the machine's load
falls on all of them alike), in this one process with the torch threads given. Each policy runs with its
pipeline settings (PipelineConfig.mpc_for) on the models of its chain in a pipeline run (RUN/models, or
RUN/points/models for the points costs).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

DEFAULT_POLICIES = ("irl:task_frame", "irl:points_frame_weighted")


def decision_rows(times: dict[str, list[float]]) -> list[dict]:
    """policy -> decision times (ms); per policy the count, p50, p95 and max, and p95 against the first's."""
    import numpy as np

    rows, ref = [], None
    for name, t in times.items():
        a = np.asarray(t, dtype=float)
        row = {"policy": name, "decisions": int(a.size),
               "p50_ms": round(float(np.percentile(a, 50)), 2) if a.size else None,
               "p95_ms": round(float(np.percentile(a, 95)), 2) if a.size else None,
               "max_ms": round(float(a.max()), 2) if a.size else None}
        if ref is None:
            ref = row["p95_ms"]
        elif ref and row["p95_ms"] is not None:
            row["p95_ratio"] = round(row["p95_ms"] / ref, 2)
        rows.append(row)
    return rows


def _policies(run: Path, names, max_steps: int) -> dict:
    """name -> (policy, SimConfig) from the pipeline run's folders, each with its pipeline settings."""
    from visirl_bringup.chains import chain_root
    from visirl_bringup.pipeline import PipelineConfig
    from visirl_bringup.policy_registry import make_policy
    from visirl_perception.train import load_detector, sim_config_for

    out = {}
    for name in names:
        root = chain_root(run, name)
        mpc = PipelineConfig().mpc_for(name)
        detector = load_detector(root / "models" / "keypoints.safetensors")
        sim = sim_config_for(detector).replace(max_steps=max_steps)
        if mpc.uses_wrist:
            sim = sim.replace(wrist_camera=True)
        out[name] = (make_policy(name, root / "models", root / "data" / "demos", mpc, sim, detector), sim)
    return out


def add_parser(bench_verbs) -> None:
    p = bench_verbs.add_parser("decisions", help="decision time of MPC policies side by side (one thread, same scenes)",
                               description=__doc__.split("\n\n")[0])
    p.add_argument("--run", type=Path, default=Path("runs/pipeline"), help="a pipeline run folder (default %(default)s)")
    p.add_argument("--policies", nargs="+", default=list(DEFAULT_POLICIES),
                   help="policies, the first the reference of the ratios (default: %(default)s)")
    p.add_argument("--episodes", type=int, default=5, help="scenes, each run by every policy (default %(default)s)")
    p.add_argument("--seed", type=int, default=64000, help="seed of the first scene (default %(default)s)")
    p.add_argument("--max-steps", type=int, default=480, help="episode length at 30 Hz (default %(default)s)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default %(default)s, as mpc_node)")
    p.add_argument("--json", type=Path, help="write the rows and every decision time to this JSON file")
    p.set_defaults(func=cmd_decisions)


def cmd_decisions(args) -> int:
    import torch

    from visirl_bringup.evaluate import run_episodes
    from visirl_compute.checkpoint import CheckpointError
    from visirl_ros.bag import BagError

    if args.episodes < 1 or args.threads < 1 or args.max_steps < 1:
        print("error: --episodes, --threads and --max-steps must be >= 1", file=sys.stderr)
        return 1
    torch.set_num_threads(args.threads)
    try:
        policies = _policies(args.run, args.policies, args.max_steps)
    except (ValueError, FileNotFoundError, CheckpointError, BagError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    times: dict[str, list[float]] = {name: [] for name in policies}
    success: dict[str, int] = {name: 0 for name in policies}
    for seed in range(args.seed, args.seed + args.episodes):
        for name, (pol, sim) in policies.items():
            (result,) = run_episodes(pol, [seed], sim, progress=False)
            times[name] += list(result.plan_ms)
            success[name] += bool(result.success)
    rows = decision_rows(times)
    print(f"decision time, {args.episodes} scenes from seed {args.seed}, {args.threads} torch thread(s) "
          f"({args.run}):")
    for r in rows:
        ratio = f", p95 {r['p95_ratio']}x the first's" if "p95_ratio" in r else ""
        print(f"  {r['policy']}: p50 {r['p50_ms']} ms, p95 {r['p95_ms']} ms, max {r['max_ms']} ms over "
              f"{r['decisions']} decisions{ratio} (placed {success[r['policy']]}/{args.episodes})")
    if args.json:
        args.json.write_text(json.dumps({"seed": args.seed, "episodes": args.episodes, "threads": args.threads,
                                         "rows": rows, "placed": success, "times_ms": times}, indent=1))
    return 0
