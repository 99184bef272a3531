"""`./visirl bench ablate`: what carries a learned MPC policy, measured on the same scenes with one part replaced.

Rows (each on the same seeds, paired with (a)):
  (a) trained      the policy as the models folder has it: irl:<cost> (its learned psi, the learned dynamics)
  (b) untrained    the same cost with psi as initialised (prepared on the same demonstrations)
  (c) no_change    the learned dynamics replaced by a model that predicts no change (keypoints and joints stay)
  (d) shuffled     the learned dynamics with its action input replaced by actions drawn from its training data's
                   action distribution (the model's input statistics), independent of the plan: its drift stays,
                   its answer to the plan goes
  (e) no_keypoints the cost's keypoint terms off (its other terms, e.g. the finger opening, stay)
Each row prints its success with the 95 % Wilson interval and the exact two-sided McNemar p against (a): a
learned part earns its place when replacing it loses scenes with a small p.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROWS = ("trained", "untrained", "no_change", "shuffled", "no_keypoints")


class NoChangeDynamics:
    """A dynamics model that predicts that nothing changes: the planned keypoints and joints stay as they are
    (no gradient reaches the actions; a planner is left with its action penalty)."""

    def __init__(self, model):
        self.cfg, self.action_dim = model.cfg, getattr(model, "action_dim", 8)

    def rollout(self, z0, q0, q_prev0, du):
        h = du.shape[1] + 1
        return z0[:, None].expand(-1, h, -1, -1) + 0 * du.sum(), q0[:, None].expand(-1, h, -1) + 0 * du.sum()


class ShuffledActionDynamics:
    """The learned model, its action input replaced by draws from its training data's action distribution (a
    Gaussian with the model's input mean and std of the action entries), seeded, independent of the plan."""

    def __init__(self, model, seed: int = 0):
        import torch

        self.model, self.cfg = model, model.cfg
        self.action_dim = model.action_dim
        n = model.action_dim
        self.mean, self.std = model.in_mean[-n:].detach(), model.in_std[-n:].detach()
        self.gen = torch.Generator().manual_seed(seed)

    def rollout(self, z0, q0, q_prev0, du):
        import torch

        noise = torch.randn(du.shape, generator=self.gen, dtype=du.dtype)
        fake = self.mean.to(du.dtype) + self.std.to(du.dtype) * noise
        return self.model.rollout(z0, q0, q_prev0, fake + 0 * du)


def keypoint_terms_off(cost):
    """The cost with its keypoint terms weighted zero (the points_frame costs' mask; the paper's costs' psi)."""
    import torch

    with torch.no_grad():
        if hasattr(cost, "mask"):
            cost.mask.zero_()
        else:
            for name in ("phi", "psi"):
                if hasattr(cost, name):
                    getattr(cost, name).zero_()
    return cost


def ablated_policies(cost_name: str, models: Path, demos: Path, mpc_cfg, sim, rows=ROWS) -> dict:
    """row -> policy: the irl:<cost_name> policy of `models` and its ablations (module docstring). The models and
    demonstrations are loaded once; each ablation is the trained policy with one part replaced."""
    import copy

    from visirl_bringup.policy_registry import make_policy
    from visirl_dynamics.train import load_dynamics
    from visirl_learning.irl import IrlConfig, build_cost
    from visirl_planner.mpc import MpcController

    trained = make_policy(f"irl:{cost_name}", models, demos, mpc_cfg, sim)
    model = load_dynamics(models / "dynamics.safetensors")
    out = {}
    for row in rows:
        if row == "trained":
            pol = trained
        else:
            pol = copy.copy(trained)  # shares the detector and the demonstrations
            dynamics, cost = model, copy.deepcopy(trained.cost)
            if row == "untrained":
                horizon = trained.demos_z.shape[1] - 1
                cost, _ = build_cost(IrlConfig(cost=cost_name), trained.demos_z.shape[2], horizon, model.cfg.image_size)
                cost.prepare(trained.demos_z, trained.demos_q, model.cfg.image_size)
                for p in cost.parameters():
                    p.requires_grad_(False)
            elif row == "no_change":
                dynamics = NoChangeDynamics(model)
            elif row == "shuffled":
                dynamics = ShuffledActionDynamics(model, seed=mpc_cfg.seed)
            elif row == "no_keypoints":
                keypoint_terms_off(cost)
            pol.cost = cost
            pol.ctrl = MpcController(dynamics, cost, mpc_cfg)
            pol.ctrl.wrist_camera = trained.ctrl.wrist_camera
        pol.name = f"{cost_name}:{row}"
        out[row] = pol
    return out


def run_ablations(policies: dict, seeds, sim, progress: bool = True) -> dict:
    """Each row's policy on the same seeds: {"rows": ablation_rows, "episodes": row -> the episodes as dicts}."""
    from visirl_bringup.evaluate import run_episodes

    results = {row: run_episodes(pol, seeds, sim, progress=progress) for row, pol in policies.items()}
    return {"rows": ablation_rows(results), "episodes": {k: [e.__dict__ for e in v] for k, v in results.items()}}


def ablation_rows(results: dict) -> list[dict]:
    """results: row -> [EpisodeResult] on the same seeds; the table rows (success, 95 % interval, McNemar p
    against the first row)."""
    from visirl_compute.stats import mcnemar_exact, wilson_interval

    names = list(results)
    ref = [bool(r.success) for r in results[names[0]]]
    rows = []
    for name in names:
        ok = [bool(r.success) for r in results[name]]
        lo, hi = wilson_interval(sum(ok), len(ok))
        row = {"row": name, "successes": sum(ok), "episodes": len(ok), "ci95": [round(lo, 3), round(hi, 3)]}
        if name != names[0]:
            only_this, only_ref, p = mcnemar_exact(ok, ref)
            row.update(only_this=only_this, only_trained=only_ref, p=p)
        rows.append(row)
    return rows


def add_parser(bench_verbs) -> None:
    p = bench_verbs.add_parser("ablate", help="a learned MPC policy with each learned part replaced, paired scenes",
                               description=__doc__.split("\n\n")[0])
    p.add_argument("--cost", required=True, help="the learned cost: the policy irl:<cost> of --models")
    p.add_argument("--models", type=Path, default=None,
                   help="models folder (keypoints.safetensors, dynamics.safetensors, irl_<cost>.safetensors; default "
                        "the pipeline run's: runs/pipeline/models, for the points costs runs/pipeline/points/models)")
    p.add_argument("--demos", type=Path, default=None,
                   help="the demonstrations the goals come from (default the pipeline run's, of the cost's chain)")
    p.add_argument("--episodes", type=int, default=50, help="scenes per row (default %(default)s)")
    p.add_argument("--seed", type=int, default=60000, help="seed of the first scene (default %(default)s)")
    p.add_argument("--scenes", default="default", help="scene family (default %(default)s)")
    p.add_argument("--rows", nargs="+", choices=ROWS, default=list(ROWS), help="which rows (default: all)")
    p.add_argument("--mpc", nargs="+", default=[], metavar="FIELD=VALUE",
                   help="MpcConfig fields over the policy's own (eval's: PipelineConfig.mpc_for), e.g. horizon=8")
    p.add_argument("--json", type=Path, help="write the rows and every episode to this JSON file")
    p.set_defaults(func=cmd_ablate)


def cmd_ablate(args) -> int:
    from visirl_compute.configs import from_mapping, parse_assignments
    from visirl_compute.checkpoint import CheckpointError
    from visirl_perception.train import load_detector, sim_config_for
    from visirl_planner.config import MpcConfig
    from visirl_ros.bag import BagError

    from visirl_bringup.chains import PIPELINE_RUN, chain_root

    if "trained" not in args.rows:
        args.rows = ["trained", *args.rows]
    root = chain_root(PIPELINE_RUN, f"irl:{args.cost}")
    args.models = args.models or root / "models"
    args.demos = args.demos or root / "data" / "demos"
    try:
        from dataclasses import asdict

        from visirl_bringup.pipeline.config import PipelineConfig

        base = asdict(PipelineConfig().mpc_for(f"irl:{args.cost}"))  # the policy's own settings, as eval's
        mpc_cfg = from_mapping(MpcConfig, {**base, **parse_assignments(args.mpc, "--mpc")})
        sim = sim_config_for(load_detector(args.models / "keypoints.safetensors")).with_scenes(args.scenes)
        policies = ablated_policies(args.cost, args.models, args.demos, mpc_cfg, sim,
                                    [r for r in ROWS if r in args.rows])
    except (ValueError, CheckpointError, BagError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    seeds = range(args.seed, args.seed + args.episodes)
    record = run_ablations(policies, seeds, sim)
    rows = record["rows"]
    print(f"ablations of irl:{args.cost} ({args.models}), {args.episodes} {args.scenes} scenes from seed {args.seed}:")
    for r in rows:
        tail = "" if "p" not in r else (f"   only this {r['only_this']}, only trained {r['only_trained']}, "
                                        f"McNemar p = {r['p']:.3g}")
        print(f"  ({'abcde'[ROWS.index(r['row'])]}) {r['row']:13s} {r['successes']:3d}/{r['episodes']} "
              f"[{100 * r['ci95'][0]:.0f}-{100 * r['ci95'][1]:.0f} %]{tail}")
    if args.json:
        args.json.write_text(json.dumps({"cost": args.cost, "models": str(args.models), "seed": args.seed,
                                         "scenes": args.scenes, **record}, indent=1, default=str))
    return 0
