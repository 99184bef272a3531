"""`./visirl train irl`: learn a cost from demonstrations by bi-level IRL."""

from __future__ import annotations

import sys
from pathlib import Path

from visirl_planner.irl import IrlConfig
from visirl_tools.cli.flags import add_config_flags, config_from_args


def add_train_parser(train_verbs) -> None:
    p = train_verbs.add_parser("irl", help="learn a cost from demonstrations by gradient-based bi-level IRL",
                               description="Bi-level IRL (Algorithm 1): N inner gradient steps on the actions "
                                           "through the learned dynamics, Adam on the cost's parameters. "
                                           "Resumes from --out if it exists.")
    p.add_argument("--demos", nargs="+", required=True, type=Path, help="demonstration folders (./visirl demos)")
    p.add_argument("--keypoints", required=True, type=Path, help="keypoint checkpoint")
    p.add_argument("--dynamics", required=True, type=Path, help="dynamics checkpoint")
    p.add_argument("--held-out", nargs="*", default=[], type=Path,
                   help="demonstration folders for the held-out IRL loss (seeds never used for training)")
    p.add_argument("--out", required=True, type=Path, help="cost checkpoint to write (.safetensors)")
    p.add_argument("--no-resume", action="store_true", help="start afresh even if --out exists")
    add_config_flags(p, IrlConfig)
    p.set_defaults(func=cmd_train_irl)


def cmd_train_irl(args) -> int:
    from visirl_dynamics.data import load_sequences
    from visirl_dynamics.train import load_dynamics
    from visirl_planner.irl import make_demo_batch, train_irl
    from visirl_tools.bag import BagError
    from visirl_tools.checkpoint import CheckpointError

    log = lambda text: print(f"note: {text}", file=sys.stderr)  # noqa: E731
    try:
        cfg = config_from_args(args, IrlConfig)
        dynamics = load_dynamics(args.dynamics)
        demos = make_demo_batch(load_sequences(args.demos, args.keypoints), log=log)
        held = make_demo_batch(load_sequences(args.held_out, args.keypoints), log=log) if args.held_out else None
        if args.no_resume and args.out.exists():
            args.out.unlink()
        record = train_irl(dynamics, demos, args.out, cfg, held_out=held,
                           data_info={"demos": [str(d) for d in args.demos], "keypoints": str(args.keypoints),
                                      "dynamics": str(args.dynamics)})
    except (ValueError, BagError, CheckpointError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    val = f", held-out {record['val_curve'][-1][1]:.4f}" if record["val_curve"] else ""
    print(f"irl ({cfg.cost}): {cfg.iterations} outer iterations on {len(demos.names)} demos in "
          f"{record.get('seconds', 0):.0f} s; IRL loss {record['initial_loss']:.4f} -> {record['final_loss']:.4f}"
          f"{val} -> {args.out} (+ {args.out.stem}_loss.png)")
    return 0
