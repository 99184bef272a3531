"""`./visirl pipeline`: the main job, every stage from demonstrations to the evaluation report (no rclpy
here: the recording stages start their own nodes in a private domain).

The verb: its parser, the PipelineConfig from --config and the flags, a dry run's list, a run's table."""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

from visirl_bringup.pipeline.config import PipelineConfig, load_pipeline_config
from visirl_bringup.pipeline.stages import run_pipeline


def add_parser(verbs) -> None:
    from visirl_compute.flags import add_config_flags
    from visirl_compute.workers import add_pool_flags

    p = verbs.add_parser("pipeline", help="the main job: demos -> keypoints -> dynamics -> IRL -> evaluation report",
                         description=__doc__.split("\n\n")[0] + " Re-runs skip finished stages.")
    p.add_argument("--out", type=Path, default=Path("runs/pipeline"), help="output folder (default %(default)s)")
    p.add_argument("--config", type=Path, help="YAML file with PipelineConfig fields (flags override it)")
    p.add_argument("--dry-run", action="store_true",
                   help="list the stages that would run and those that are cached, then stop (nothing is written)")
    add_pool_flags(p)
    add_config_flags(p, PipelineConfig)
    p.set_defaults(func=cmd_pipeline)


def cmd_pipeline(args) -> int:
    from visirl_compute.checkpoint import CheckpointError
    from visirl_ros.bag import BagError

    try:
        cfg = pipeline_config(args)
        t0 = time.monotonic()
        if args.dry_run:
            return _dry_run(args.out, cfg)
        report = _run(args, cfg)
    except (ValueError, BagError, CheckpointError, FileExistsError, RuntimeError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(report["table"])
    print(f"pipeline: {time.monotonic() - t0:.0f} s; report {report['report']}")
    return 0


def pipeline_config(args) -> PipelineConfig:
    """The PipelineConfig of a `pipeline` call: the --config file's fields, and over them the flags given."""
    from visirl_compute.configs import from_mapping
    from visirl_compute.flags import config_from_args

    flags = config_from_args(args, PipelineConfig)
    given = {f.name: getattr(flags, f.name) for f in dataclasses.fields(PipelineConfig)
             if getattr(args, f"PipelineConfig.{f.name}", None) is not None}
    if args.config:
        return load_pipeline_config(args.config, **given)
    return from_mapping(PipelineConfig, given)


def _dry_run(out: Path, cfg: PipelineConfig) -> int:
    """--dry-run: the stages that would run, then how many would and how many are cached."""
    plan = run_pipeline(out, cfg, log=lambda _t: None, dry_run=True)
    for name in plan["would_run"]:
        print(f"would run  {name}")
    print(f"pipeline --dry-run: {len(plan['would_run'])} stages would run, {len(plan['cached'])} are cached in {out}")
    return 0


def _run(args, cfg: PipelineConfig) -> dict:
    """Every stage, on the workers the flags ask for; the stage lines go above the stage bar of a parallel run
    (tqdm.write) instead of through it."""
    from tqdm import tqdm
    from visirl_compute.workers import pool_from_args

    return run_pipeline(args.out, cfg, log=lambda t: tqdm.write(t, file=sys.stderr), pool=pool_from_args(args))
