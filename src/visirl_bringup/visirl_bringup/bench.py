"""`./visirl bench mpc`: replanning latency of the planners, and closed-loop reach success in the sim.

Latency: `plan()` wall time (p50/p95 over repeated replans from a real rendered start state, warm-started
as in the controller) for the gradient and the sampling (CEM) planner, horizons 10 and 20, on 1 and 2
torch threads. Reach: the hand-written `keypoint_goal` cost toward a goal image (visirl_bringup.reach),
closed loop in the simulator, success rate with a 95 % Wilson interval over held-out seeds.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np


def latency(dynamics, detector, cfg, repeats: int = 100, rounds: int = 5) -> dict:
    import torch

    from visirl_perception.keypoint_net import images_to_tensor
    from visirl_planner.costs import Goal
    from visirl_planner.registry import make_cost
    from visirl_planner.mpc import PlanState, make_planner
    from visirl_sim.panda_env import PandaPickPlaceEnv
    from visirl_sim.robot import PandaKinematics
    from visirl_bringup.reach import goal_image

    from visirl_perception.train import sim_config_for

    with PandaPickPlaceEnv(sim_config_for(detector)) as env:
        obs = env.reset(12345)
        kin = PandaKinematics()
        rgb_goal = goal_image(env, kin, 0.12)[0]
        kin.close()
    with torch.no_grad():
        z = detector(images_to_tensor(obs.rgb))[0].numpy()
        goal = Goal(detector(images_to_tensor(rgb_goal)))
    cost = make_cost("keypoint_goal", num_keypoints=dynamics.cfg.num_keypoints)
    state = PlanState.single(z, obs.joint_position, obs.joint_position)
    out = {}
    for threads in (1, 2):
        torch.set_num_threads(threads)
        # Configurations interleaved in rounds, so that a slow spell of the machine hits all of them alike.
        runs = {}
        for planner in ("gradient", "cem"):
            for horizon in (10, 20):
                runs[f"{planner}/H{horizon}/{threads}thr"] = [
                    make_planner(dynamics, replace(cfg, planner=planner, horizon=horizon)), None, []]
        for rnd in range(rounds + 1):
            for key, run in runs.items():
                p, warm, times = run
                for _ in range(repeats // rounds):
                    t0 = time.perf_counter()
                    r = p.plan(state, cost, goal, warm)
                    if rnd:  # round 0 warms up
                        times.append(time.perf_counter() - t0)
                    warm = torch.cat([r.du[:, 1:], r.du[:, -1:]], 1)
                run[1] = warm
        for key, (_, _, times) in runs.items():
            out[key] = {"p50_ms": round(1000 * float(np.median(times)), 2),
                        "p95_ms": round(1000 * float(np.percentile(times, 95)), 2), "plans": len(times)}
    torch.set_num_threads(1)
    return out


#: The reach task's costs: the goal image's keypoints only, and keypoints + the goal pose's arm joints.
REACH_COSTS = {"keypoints": {}, "keypoints+joints": {"joint_weight": 10.0}}


def reach(dynamics, detector, cfg, episodes: int, seed: int, cost: str = "keypoints", progress: bool = True) -> dict:
    from visirl_planner.registry import make_cost
    from visirl_bringup.reach import run_reach
    from visirl_compute.stats import wilson_interval

    kw = REACH_COSTS[cost]
    results = run_reach(dynamics, detector, lambda: make_cost("keypoint_goal",
                                                              num_keypoints=dynamics.cfg.num_keypoints, **kw),
                        cfg, range(seed, seed + episodes), progress=progress, with_joints="joint_weight" in kw)
    n_ok = sum(r.success for r in results)
    lo, hi = wilson_interval(n_ok, len(results))
    final = np.array([r.final_distance for r in results])
    return {"planner": cfg.planner, "cost": cost, "episodes": len(results), "successes": n_ok,
            "success_rate": n_ok / len(results), "tolerance_cm": 3.0, "ci95": [round(lo, 3), round(hi, 3)],
            "start_distance_cm_median": round(100 * float(np.median([r.start_distance for r in results])), 1),
            "final_distance_cm_median": round(100 * float(np.median(final)), 1),
            "min_distance_cm_median": round(100 * float(np.median([r.min_distance for r in results])), 1),
            "plan_ms_median": round(float(np.median([t for r in results for t in r.plan_ms])), 2),
            "per_seed": [{"seed": r.seed, "success": r.success, "final_cm": round(100 * r.final_distance, 1)}
                         for r in results]}


def add_bench_parser(bench_verbs) -> None:
    from visirl_planner.config import MpcConfig
    from visirl_compute.flags import add_config_flags

    p = bench_verbs.add_parser("mpc", help="MPC replanning latency and closed-loop reach success",
                               description=__doc__.split("\n\n")[0])
    p.add_argument("--dynamics", required=True, type=Path, help="dynamics checkpoint")
    p.add_argument("--keypoints", required=True, type=Path, help="keypoint checkpoint")
    p.add_argument("--reach-episodes", type=int, default=50, help="closed-loop reach episodes (0 = skip)")
    p.add_argument("--reach-planners", nargs="+", default=["gradient"], choices=["gradient", "cem"],
                   help="planners to run the reach task with (default gradient)")
    p.add_argument("--reach-costs", nargs="+", default=list(REACH_COSTS), choices=list(REACH_COSTS),
                   help="goal terms of the reach cost: the goal image's keypoints only, or keypoints + the goal "
                        "pose's joints (default: both)")
    p.add_argument("--first-seed", type=int, default=9000, help="first reach seed (default %(default)s; held out)")
    p.add_argument("--no-latency", action="store_true", help="skip the latency measurement")
    p.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    add_config_flags(p, MpcConfig, exclude=("planner",))
    p.set_defaults(func=cmd_bench_mpc)


def cmd_bench_mpc(args) -> int:
    import torch

    from visirl_dynamics.train import load_dynamics
    from visirl_perception.train import load_detector
    from visirl_planner.config import MpcConfig
    from visirl_compute.checkpoint import CheckpointError
    from visirl_compute.flags import config_from_args

    try:
        dynamics = load_dynamics(args.dynamics)
        detector = load_detector(args.keypoints)
        cfg = config_from_args(args, MpcConfig)
    except (ValueError, CheckpointError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if detector.cfg.num_keypoints != dynamics.cfg.num_keypoints:
        print(f"error: {args.keypoints} has K={detector.cfg.num_keypoints}, {args.dynamics} expects "
              f"K={dynamics.cfg.num_keypoints}", file=sys.stderr)
        return 1
    torch.set_num_threads(1)
    result = {"dynamics": str(args.dynamics), "keypoints": str(args.keypoints), "config": asdict(cfg)}
    if not args.no_latency:
        result["latency"] = latency(dynamics, detector, cfg)
    if args.reach_episodes > 0:
        result["reach"] = [reach(dynamics, detector, replace(cfg, planner=pl), args.reach_episodes, args.first_seed,
                                 cost) for pl in args.reach_planners for cost in args.reach_costs]
    print(format_report(result))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 0


def format_report(r: dict) -> str:
    c = r["config"]
    lines = [f"mpc: {r['dynamics']} with {r['keypoints']}; {c['iterations']} iterations per replan, "
             f"optimizer {c['optimizer']}, lr {c['lr']}, CEM population {c['population']}"]
    if "latency" in r:
        lines.append("  replanning latency (plan(), warm-started), p50 / p95 ms:")
        for key, v in r["latency"].items():
            lines.append(f"    {key:22s} {v['p50_ms']:7.2f} / {v['p95_ms']:.2f}")
    for rr in r.get("reach", []):
        lines.append(f"  reach above the cube ({rr['planner']}, cost on {rr['cost']}): {rr['successes']}/{rr['episodes']} "
                     f"within {rr['tolerance_cm']:g} cm at the end ({100 * rr['success_rate']:.0f} %, 95 % CI {100 * rr['ci95'][0]:.0f}-{100 * rr['ci95'][1]:.0f} %); "
                     f"gripper to goal median {rr['start_distance_cm_median']} cm at start, "
                     f"{rr['min_distance_cm_median']} cm closest, {rr['final_distance_cm_median']} cm at the end; "
                     f"plan {rr['plan_ms_median']} ms median")
    return "\n".join(lines)


# --- bench irl ---------------------------------------------------------------------------------


def add_irl_bench_parser(bench_verbs) -> None:
    p = bench_verbs.add_parser("irl", help="IRL: time per outer iteration, held-out loss per cost at equal wall time",
                               description="For each cost (and feature matching), train from scratch for the same "
                                           "wall-clock budget, then report seconds per outer iteration and the IRL "
                                           "loss on held-out demonstrations.")
    p.add_argument("--demos", nargs="+", required=True, type=Path, help="demonstration folders")
    p.add_argument("--held-out", nargs="+", required=True, type=Path, help="held-out demonstration folders")
    p.add_argument("--keypoints", required=True, type=Path, help="keypoint checkpoint")
    p.add_argument("--dynamics", required=True, type=Path, help="dynamics checkpoint")
    p.add_argument("--seconds", type=float, default=60.0, help="wall-clock budget per cost (default %(default)s)")
    p.add_argument("--costs", nargs="+", default=["weighted", "time_dependent", "rbf", "relational", "fm"],
                   help="costs to compare (fm = feature matching)")
    p.add_argument("--out", type=Path, default=Path("runs/bench_irl"), help="folder for checkpoints and the plot")
    p.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    p.set_defaults(func=cmd_bench_irl)


def cmd_bench_irl(args) -> int:
    import shutil

    import torch

    from visirl_dynamics.data import load_sequences
    from visirl_dynamics.train import load_dynamics
    from visirl_learning.baselines import FmConfig, train_fm
    from visirl_learning.irl import BilevelIrl, IrlConfig, plot_curves, train_irl
    from visirl_planner.registry import load_cost
    from visirl_dynamics.data import make_demo_batch
    from visirl_ros.bag import BagError
    from visirl_compute.checkpoint import CheckpointError

    try:
        dynamics = load_dynamics(args.dynamics)
        quiet = lambda _t: None  # noqa: E731
        demos = make_demo_batch(load_sequences(args.demos, args.keypoints, progress=False), log=quiet)
        held = make_demo_batch(load_sequences(args.held_out, args.keypoints, progress=False), log=quiet)
    except (ValueError, BagError, CheckpointError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    shutil.rmtree(args.out, ignore_errors=True)
    args.out.mkdir(parents=True)
    rows, ckpts = {}, []
    for name in args.costs:
        path = args.out / f"{name}.safetensors"
        t0 = time.monotonic()
        if name == "fm":
            iters = 1
            while True:  # as many projection iterations as fit in the budget (each run restarts: measured)
                t1 = time.monotonic()
                rec = train_fm(dynamics, demos, path, FmConfig(iterations=iters), progress=False)
                if time.monotonic() - t0 + (time.monotonic() - t1) * 2 > args.seconds:
                    break
                iters *= 2
            steps, seconds = iters, rec["seconds"]
            cfg = IrlConfig(cost="weighted")
            ckpts.append(path)
        else:
            cfg = IrlConfig(cost=name, iterations=10**7, checkpoint_every=10**6)
            rec = train_irl(dynamics, demos, path, cfg, progress=False, max_seconds=args.seconds)
            steps, seconds = rec["curve"][-1][0] if rec["curve"] else 0, rec["seconds"]
            ckpts.append(path)
        cost = load_cost(path)
        for p in cost.parameters():
            p.requires_grad_(True)
        scorer = BilevelIrl(dynamics, cost, cfg, held.z.shape[1] - 1)
        held_loss = float(scorer.loss(held, create_graph=False).detach())
        scorer0 = BilevelIrl(dynamics, cost, cfg, demos.z.shape[1] - 1)
        train_loss = float(scorer0.loss(demos, create_graph=False).detach())
        rows[name] = {"outer_iterations": int(steps), "seconds": round(seconds, 1),
                      "s_per_iteration": round(seconds / max(steps, 1), 4), "train_loss": round(train_loss, 4),
                      "held_out_loss": round(held_loss, 4), "initial_train_loss": round(rec.get("initial_loss",
                                                                                                rec["curve"][0][1]), 4)}
        torch.set_num_threads(1)
    png = plot_curves(ckpts, args.out / "irl_loss.png") if ckpts else None
    print(f"irl: {len(demos.names)} demos, {len(held.names)} held-out, {args.seconds:g} s per cost")
    print(f"  {'cost':16s} {'iterations':>10s} {'s/iteration':>12s} {'train loss':>18s} {'held-out loss':>14s}")
    for name, r in rows.items():
        print(f"  {name:16s} {r['outer_iterations']:>10d} {r['s_per_iteration']:>12.4f} "
              f"{r['initial_train_loss']:>8.3f} -> {r['train_loss']:<7.3f} {r['held_out_loss']:>14.4f}")
    if png:
        print(f"  plot: {png}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


# --- bench irl-curve ---------------------------------------------------------------------------


def add_irl_curve_bench_parser(bench_verbs) -> None:
    p = bench_verbs.add_parser("irl-curve", help="closed-loop success against outer IRL iterations, for one cost",
                               description="Train one cost's psi by bi-level IRL and, at each of the given outer "
                                           "iterations (one run, resumed from checkpoint to checkpoint), evaluate "
                                           "the MPC with it in closed loop on the same held-out scenes: success "
                                           "(95 % CI) beside the held-out IRL loss. Writes a PNG of both curves.")
    p.add_argument("--models", required=True, type=Path,
                   help="folder with keypoints.safetensors and dynamics.safetensors (e.g. runs/pipeline/models)")
    p.add_argument("--demos", required=True, type=Path, help="demonstration folder")
    p.add_argument("--held-out", nargs="*", default=[], type=Path, help="held-out demonstration folders")
    p.add_argument("--calibration", nargs="*", default=[], type=Path,
                   help="task_frame: further episodes for the cube locator (the pipeline gives its held-out demos)")
    p.add_argument("--cost", default="task_frame", help="cost to train (default %(default)s)")
    p.add_argument("--at", nargs="+", type=int, default=[0, 1000, 2000, 3000, 5000],
                   help="outer iterations to evaluate at; 0: the untrained cost (default %(default)s)")
    p.add_argument("--episodes", type=int, default=20, help="scenes per evaluation (default %(default)s)")
    p.add_argument("--seed", type=int, default=20000, help="first scene seed (default %(default)s)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default %(default)s)")
    p.add_argument("--irl", nargs="*", default=[], metavar="FIELD=VALUE",
                   help="further IrlConfig fields (e.g. inner_horizon=4 inner_optimizer=adam inner_steps=30: the "
                        "controller's problem; ./visirl train irl --help lists them)")
    p.add_argument("--out", type=Path, default=Path("runs/bench_irl_curve"),
                   help="folder for the cost checkpoint and the plot (replaced)")
    p.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    from visirl_compute.workers import add_pool_flags

    add_pool_flags(p)
    p.set_defaults(func=cmd_bench_irl_curve)


def _curve_policy(name: str, models: Path, ckpt: Path, demos, mpc_cfg):
    """The MPC policy of a cost checkpoint outside the models folder (bench irl-curve's workers build it)."""
    from visirl_dynamics.train import load_dynamics
    from visirl_perception.train import load_detector
    from visirl_planner.mpc_policy import MpcPolicy
    from visirl_planner.registry import load_cost

    return MpcPolicy(name, load_detector(models / "keypoints.safetensors"),
                     load_dynamics(models / "dynamics.safetensors"), load_cost(ckpt), demos.z, mpc_cfg, demos.q,
                     demos.u)


def cmd_bench_irl_curve(args) -> int:
    import shutil

    import torch

    from visirl_dynamics.data import load_sequences
    from visirl_dynamics.train import load_dynamics
    from visirl_perception.train import load_detector, sim_config_for
    from visirl_learning.config import LEARNABLE_COSTS
    import functools

    from visirl_bringup.evaluate import evaluate, summarize
    from visirl_learning.irl import IrlConfig, train_irl
    from visirl_dynamics.data import make_demo_batch
    from visirl_compute.workers import pool_from_args
    from visirl_bringup.pipeline import PipelineConfig
    from visirl_ros.bag import BagError
    from visirl_compute.checkpoint import CheckpointError

    if args.cost not in LEARNABLE_COSTS:
        print(f"error: unknown cost {args.cost!r} (one of {', '.join(sorted(LEARNABLE_COSTS))})", file=sys.stderr)
        return 1
    if min(args.at) < 0 or args.episodes < 1 or args.threads < 1:
        print("error: --at must be >= 0 (0: the untrained cost), --episodes and --threads >= 1", file=sys.stderr)
        return 1
    torch.set_num_threads(args.threads)
    try:
        pool = pool_from_args(args, args.threads)
        dynamics = load_dynamics(args.models / "dynamics.safetensors")
        detector = load_detector(args.models / "keypoints.safetensors")

        def load(dirs):
            if not dirs:
                return None
            seqs = load_sequences(dirs, args.models / "keypoints.safetensors", progress=False)
            return make_demo_batch(seqs, log=lambda _t: None)

        demos, held, calib = load([args.demos]), load(args.held_out), load(args.calibration)
    except (ValueError, BagError, CheckpointError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    shutil.rmtree(args.out, ignore_errors=True)
    args.out.mkdir(parents=True)
    ckpt = args.out / f"irl_{args.cost}.safetensors"
    policy_name = f"irl:{args.cost}"
    try:
        from visirl_compute.configs import parse_assignments

        extra = parse_assignments(args.irl, "--irl")
        cfg = IrlConfig(**{**extra, "cost": args.cost, "iterations": max(args.at), "threads": args.threads})
    except (TypeError, ValueError) as exc:
        print(f"error: --irl: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 1
    mpc_cfg = PipelineConfig().mpc_for(policy_name)
    sim = sim_config_for(detector)
    if mpc_cfg.uses_wrist:  # the policy's wrist camera (as ./visirl eval renders it)
        sim = sim.replace(wrist_camera=True)
    seeds = range(args.seed, args.seed + args.episodes)
    import contextlib

    from visirl_compute.workers import machine_cores, ray_session

    rows = []
    # One Ray for every evaluation of the curve (each builds its workers for the checkpoint of its point).
    with contextlib.nullcontext() if pool.local else ray_session(pool.address, machine_cores()):
        for k in sorted(set(args.at)):
            rec = train_irl(dynamics, demos, ckpt, cfg, held_out=held, progress=False, stop_after=k, calibration=calib)
            torch.set_num_threads(args.threads)
            row = {"iterations": k}
            if held is not None:  # train_irl scores the held-out demos at the step it stops at
                row["held_out_loss"] = rec["val_curve"][-1][1]
            factory = functools.partial(_curve_policy, policy_name, args.models, ckpt, demos, mpc_cfg)
            results, _f, _e = evaluate(factory, args.models, args.demos, mpc_cfg, sim, seeds, pool,
                                       built=factory() if pool.local else None)
            s = summarize(results)
            row.update(successes=s["successes"], episodes=s["episodes"], ci95=s["ci95"],
                       final_distance_cm_median=s["final_distance_cm_median"],
                       success_by_seed=[bool(r.success) for r in results])  # for paired tests between points
            rows.append(row)
            print(f"  {k:>6d} iterations: {s['successes']}/{s['episodes']} "
                  f"({100 * s['ci95'][0]:.0f}-{100 * s['ci95'][1]:.0f} %)"
                  + (f", held-out L_IRL {row['held_out_loss']:.3f}" if "held_out_loss" in row else ""), flush=True)
    from visirl_compute.stats import mcnemar_exact

    for r in rows[1:]:  # each point paired against the first (e.g. the untrained cost, --at 0) on the same scenes
        only, first, p = mcnemar_exact(r["success_by_seed"], rows[0]["success_by_seed"])
        r["paired_against_first"] = {"only_this": only, "only_first": first, "p_exact_mcnemar": round(p, 4)}
    png = _plot_irl_curve(rows, args.out / "irl_curve.png", policy_name)
    print(f"irl-curve ({policy_name}, {args.episodes} scenes from seed {args.seed}; {args.models}):")
    print(f"  {'iterations':>10s} {'success':>10s} {'95 % CI':>10s} {'held-out L_IRL':>15s}")
    for r in rows:
        pair = r.get("paired_against_first")
        print(f"  {r['iterations']:>10d} {r['successes']:>4d}/{r['episodes']:<5d} "
              f"{100 * r['ci95'][0]:>4.0f}-{100 * r['ci95'][1]:.0f} % {r.get('held_out_loss', float('nan')):>15.3f}"
              + ("" if pair is None else f"   against {rows[0]['iterations']}: {pair['only_this']} only here, "
                 f"{pair['only_first']} only there, exact McNemar p = {pair['p_exact_mcnemar']:.3f}"))
    print(f"  plot: {png}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


def _plot_irl_curve(rows: list[dict], path: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = [r["iterations"] for r in rows]
    rate = [100 * r["successes"] / r["episodes"] for r in rows]
    lo = [100 * r["ci95"][0] for r in rows]
    hi = [100 * r["ci95"][1] for r in rows]
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=120)
    ax.plot(it, rate, "o-", color="tab:blue", label="success")
    ax.fill_between(it, lo, hi, color="tab:blue", alpha=0.15, label="95 % CI")
    ax.set_xlabel("outer IRL iterations")
    ax.set_ylabel("closed-loop success (%)", color="tab:blue")
    ax.set_ylim(0, 100)
    if all("held_out_loss" in r for r in rows):
        ax2 = ax.twinx()
        ax2.plot(it, [r["held_out_loss"] for r in rows], "s--", color="tab:red")
        ax2.set_ylabel("held-out L_IRL", color="tab:red")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
