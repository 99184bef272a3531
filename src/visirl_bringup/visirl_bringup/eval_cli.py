"""`./visirl eval`: success rate of a policy on held-out scenes, with bags and figures on request."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import NamedTuple

from visirl_learning.config import LEARNABLE_COSTS


def add_parser(verbs) -> None:
    from visirl_compute.flags import add_config_flags
    from visirl_planner.config import MpcConfig

    p = verbs.add_parser("eval", help="closed-loop success of a policy on held-out scenes",
                         description=__doc__.split("\n\n")[0] + " Policies: expert, bc, replay, fm, irl:<cost>, airl, airl:<checkpoint>.")
    p.add_argument("--policy", required=True,
                   help=f"expert | bc | replay | fm | irl:<cost> ({', '.join(LEARNABLE_COSTS)}) | airl | airl:<name> "
                        "(models/airl_<name>.safetensors, e.g. airl:privileged)")
    p.add_argument("--models", type=Path, default=None,
                   help="folder with keypoints.safetensors, dynamics.safetensors, bc.safetensors, replay.safetensors, "
                        "fm.safetensors, irl_<cost>.safetensors (default runs/pipeline/models; for the points costs "
                        "runs/pipeline/points/models, the pipeline's points chain)")
    p.add_argument("--demos", type=Path, default=None,
                   help="demonstrations the MPC policies take their relative goal from (default "
                        "runs/pipeline/data/demos; for the points costs runs/pipeline/points/data/demos)")
    p.add_argument("--episodes", type=int, default=100, help="number of scenes (default %(default)s)")
    p.add_argument("--seed", type=int, default=20000, help="first scene seed (default %(default)s: the development "
                                                           "scenes; no demo or training episode uses 20000 and up, and "
                                                           "docs/benchmarks.md#seeds lists the ranges never run)")
    p.add_argument("--scenes", default="default", choices=["default", "moved_target", "pushed_cube"],
                   help="scene family (visirl_sim.config.SCENES): default; moved_target (the target cube within "
                        "+-8 cm of (0.5, 0) per episode); pushed_cube (the cube shifted 4-6 cm once the gripper comes "
                        "within 10 cm). Default %(default)s")
    p.add_argument("--max-steps", type=int,
                   help="episode length in control steps at 30 Hz (default the simulator's 480 = 16 s; the pipeline's "
                        "eval_max_steps)")
    p.add_argument("--json", type=Path, help="write the figures to this JSON file")
    p.add_argument("--record", type=Path, help="write every rollout as a bag into this (new) folder")
    p.add_argument("--figures", type=Path, help="write a frame strip PNG and a rollout GIF of the first episode here")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads of the in-process policy (default %(default)s, as mpc_node; on a 2-core "
                        "machine two evaluations side by side beat one with 2 threads)")
    p.add_argument("--prior-only", action="store_true",
                   help="airl policies: act with the agent's prior (its mean action) instead of planning: what the "
                        "planner adds (in process only)")
    p.add_argument("--airl-planner", nargs="+", default=[], metavar="FIELD=VALUE",
                   help="airl policies: plan with these TdmpcConfig planner settings instead of the trained agent's "
                        "(horizon, num_samples, num_pi_trajs, iterations, num_elites, temperature, min_std, max_std, "
                        "plan_q; "
                        "e.g. --airl-planner horizon=1 max_std=0.5; in process only)")
    p.add_argument("--ros", action="store_true",
                   help="run through the ROS graph: sim_node (lockstep), keypoint_node and mpc_node, agent_node or expert_node "
                        "as processes, in a ROS domain of their own (policies expert, fm, irl:<cost>; airl with agent_node)")
    from visirl_compute.workers import add_pool_flags

    add_pool_flags(p)
    add_config_flags(p, MpcConfig, exclude=("seed",))
    p.set_defaults(func=cmd_eval)


def mpc_config(args, policy: str):
    """The MpcConfig of an evaluation: the flags given, over the policy's defaults (for irl:task_frame the
    pipeline's `task_frame_mpc`, for irl:keypoint_frame its `keypoint_frame_mpc`: they need other planner settings than
    MpcConfig's defaults)."""
    from dataclasses import asdict

    from visirl_compute.configs import from_mapping

    from visirl_bringup.pipeline import PipelineConfig

    base = PipelineConfig().mpc_for(policy)
    given = {k.split(".", 1)[1]: v for k, v in vars(args).items() if k.startswith("MpcConfig.") and v is not None}
    return from_mapping(type(base), {**asdict(base), **given})


class Episodes(NamedTuple):
    """What an evaluation ran: the results, the first episode's frames (in process, when asked), the worker pool
    (in process) and the recorded bags' names (with --record)."""

    results: list
    frames: list | None
    pool: object | None
    bags: list[str] | None


def cmd_eval(args) -> int:
    from visirl_compute.checkpoint import CheckpointError
    from visirl_ros.bag import BagError

    problem = _bad_args(args)
    if problem:
        return _error(problem)
    _default_folders(args)
    import torch

    torch.set_num_threads(args.threads)
    try:
        mpc_cfg, sim, planner, policy = _setup(args)
    except (ValueError, BagError, CheckpointError) as exc:
        return _error(exc)
    t0 = time.monotonic()
    try:
        run = (_run_ros(args, policy, mpc_cfg, sim) if args.ros
               else _run_in_process(args, policy, mpc_cfg, sim, planner))
    except (ValueError, RuntimeError, BagError, CheckpointError) as exc:
        return _error(exc)
    summary = _summary(args, run, planner, t0)
    disagree = _recheck_bags(args, sim, run, summary) if args.record else []
    if args.figures:
        _write_figures(args, run.frames)
    _print_summary(args, summary)
    if args.json:
        args.json.write_text(json.dumps({"summary": summary, "episodes": [r.__dict__ for r in run.results]}, indent=1))
    if disagree:
        return _error(f"the simulator's success and its re-check from the bags disagree on {len(disagree)} "
                      f"episode(s), seeds {', '.join(disagree)}: see visirl_sim.success")
    return 0


def _default_folders(args) -> None:
    """--models and --demos where not given: the pipeline run's, of the policy's chain (RUN/points for the points
    costs)."""
    from visirl_bringup.chains import PIPELINE_RUN, chain_root

    root = chain_root(PIPELINE_RUN, args.policy)
    args.models = args.models or root / "models"
    args.demos = args.demos or root / "data" / "demos"


def _error(problem) -> int:
    print(f"error: {problem}", file=sys.stderr)
    return 1


def _bad_args(args) -> str | None:
    """What is wrong with the flags, found before anything is loaded (None: nothing)."""
    from visirl_bringup.policy_registry import check_policy_name

    if args.ros and args.policy in ("bc", "replay"):
        return f"--ros: {args.policy} has no node; --ros runs expert, fm, irl:<cost> and airl"
    if args.episodes < 1 or args.threads < 1 or (args.max_steps is not None and args.max_steps < 1):
        return "--episodes, --threads and --max-steps must be >= 1"
    try:
        check_policy_name(args.policy)
    except ValueError as exc:
        return str(exc)
    if args.record and args.record.exists() and any(args.record.iterdir()):
        return f"{args.record}: exists and is not empty"
    return None


def _setup(args):
    """(MpcConfig, SimConfig, airl planner settings, policy) of the evaluation; ValueError, BagError or
    CheckpointError where the flags or the models do not fit."""
    from visirl_compute.configs import parse_assignments

    from visirl_bringup.policy_registry import make_policy

    mpc_cfg = mpc_config(args, args.policy)
    detector = None
    if args.policy != "expert":
        from visirl_perception.train import load_detector

        detector = load_detector(args.models / "keypoints.safetensors")
    sim = _sim_config(args, detector, mpc_cfg)
    if args.prior_only and (args.ros or not args.policy.startswith("airl")):
        raise ValueError("--prior-only: airl policies in process only")
    planner = parse_assignments(args.airl_planner, "--airl-planner")
    if planner and (args.ros or args.prior_only):
        raise ValueError("--airl-planner: in process only, and not with --prior-only (which does not plan)")
    policy = make_policy(args.policy, args.models, args.demos, mpc_cfg, sim, detector, prior_only=args.prior_only,
                         planner=planner)
    return mpc_cfg, sim, planner, policy


def _sim_config(args, detector, mpc_cfg):
    """The scenes, rendered as the detector was trained: its image size, views and cameras (64 px for the
    expert), of the --scenes family and --max-steps long."""
    from visirl_sim.config import SimConfig

    if detector is None:
        sim = SimConfig(image_size=64)
    else:
        from visirl_perception.train import sim_config_for

        sim = sim_config_for(detector)
    sim = sim.with_scenes(args.scenes)
    if args.max_steps is not None:
        sim = sim.replace(max_steps=args.max_steps)
    if mpc_cfg.uses_wrist:
        sim = sim.replace(wrist_camera=True)  # the policy's wrist camera (the cube's yaw, position)
    return sim


def _run_ros(args, policy, mpc_cfg, sim) -> Episodes:
    """The episodes through the ROS graph (visirl_bringup.ros_eval), with an index of the bags it records."""
    from visirl_bringup.ros_eval import run_episodes_ros, write_index

    if args.figures:
        print("note: --figures is written by the in-process evaluation only; ignored with --ros", file=sys.stderr)
        args.figures = None
    if args.record:
        args.record.mkdir(parents=True, exist_ok=True)
    from visirl_bringup.evaluate import sim_for

    sim = sim_for(policy, sim)  # an RGB-D camera for a policy of 3D keypoints (keypoint_node lifts them then)
    results, seconds = run_episodes_ros(args.policy, args.models, getattr(policy, "demos_z", None), mpc_cfg, sim,
                                        _seeds(args), record=args.record, demos_q=getattr(policy, "demos_q", None),
                                        demos_u=getattr(policy, "demos_u", None))
    if not args.record:
        return Episodes(results, None, None, None)
    write_index(args.record, args.policy, sim, args.seed, results, seconds)
    return Episodes(results, None, None, [f"eval_{i:03d}" for i in range(len(results))])


def _run_in_process(args, policy, mpc_cfg, sim, planner) -> Episodes:
    """The episodes in this process, or on worker processes where the flags ask for them."""
    from visirl_compute.workers import pool_from_args

    from visirl_bringup.evaluate import evaluate

    pool = pool_from_args(args, args.threads)
    results, frames, entries = evaluate(args.policy, args.models, args.demos, mpc_cfg, sim, _seeds(args), pool,
                                        record=args.record, frames=bool(args.figures), prior_only=args.prior_only,
                                        built=policy, planner=planner)
    return Episodes(results, frames, pool, [e["bag"] for e in entries] if args.record else None)


def _seeds(args) -> range:
    return range(args.seed, args.seed + args.episodes)


def _summary(args, run: Episodes, planner: dict, t0: float) -> dict:
    """The evaluation's figures (visirl_bringup.evaluate.summarize), with what was evaluated, how and how fast."""
    from visirl_bringup.evaluate import summarize

    summary = summarize(run.results)
    if planner:
        summary["planner"] = planner
    summary.update(policy=args.policy + (" (prior only)" if args.prior_only else "")
                   + (" (planner " + " ".join(args.airl_planner) + ")" if planner else ""), first_seed=args.seed,
                   scenes=args.scenes, seconds=round(time.monotonic() - t0, 1),
                   through="ROS graph" if args.ros else "in process")
    if not args.ros:
        pool = run.pool
        summary.update(workers=1 if pool.local else (pool.resolved_workers() if pool.address is None
                                                     else pool.workers or "cluster"),
                       through="in process" if pool.local else "worker processes (Ray)",
                       episodes_per_second=round(len(run.results) / max(summary["seconds"], 1e-9), 3))
    return summary


def _recheck_bags(args, sim, run: Episodes, summary: dict) -> list[str]:
    """Each episode's success re-checked from its bag alone, into `summary`; the episodes where the two disagree."""
    from visirl_sim.success import success_from_bag

    rechecked = [success_from_bag(args.record / name, sim) for name in run.bags]
    summary["rechecked_from_bags"] = int(sum(rechecked))
    summary["recheck_agrees"] = rechecked == [r.success for r in run.results]
    return [f"{r.seed} (sim {'success' if r.success else 'failure'}, bag {'success' if b else 'failure'})"
            for r, b in zip(run.results, rechecked) if b != r.success]


def _write_figures(args, frames) -> None:
    """--figures: the first episode's frame strip and rollout GIF."""
    from visirl_bringup.evaluate import frame_strip, write_gif

    args.figures.mkdir(parents=True, exist_ok=True)
    tag = args.policy.replace(":", "_")
    frame_strip(frames, args.figures / f"{tag}_frames.png", title=f"{args.policy}, seed {args.seed}")
    write_gif(frames, args.figures / f"{tag}_rollout.gif")


def _print_summary(args, summary: dict) -> None:
    scenes = "" if args.scenes == "default" else f" ({args.scenes} scenes)"
    lo, hi = summary["ci95"]
    print(f"eval {args.policy}{scenes}: {summary['successes']}/{summary['episodes']} successful "
          f"({100 * summary['success_rate']:.0f} %, 95 % CI {100 * lo:.0f}-{100 * hi:.0f} %; "
          f"{summary['successes_5_step_predicate']} by the old 5-step predicate), cube to target "
          f"{summary['final_distance_cm_median']} cm median, {summary['episode_steps_mean']} steps mean; stages: "
          + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in summary["stages"].items())
          + f" (gripper to cube {summary['min_gripper_to_cube_cm_median']} cm at closest, median); "
          + f"{summary['seconds']} s ({summary['through']})"
          + (f"; re-checked from bags: {summary['rechecked_from_bags']} successful" if args.record else ""))
    from visirl_bringup.pipeline.report import acted_note

    acted = acted_note(summary)
    if acted:
        print(f"  which acted: {acted} (the rest the prior's: TdmpcConfig.plan_gate)")
    if "success_by_cube_distance_from_base" in summary:
        print("  by the cube's distance from the robot's base: "
              + ", ".join(f"{k} {v}" for k, v in summary["success_by_cube_distance_from_base"].items()))
