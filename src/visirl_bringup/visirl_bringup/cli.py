"""`python -m visirl_bringup.cli <verb> ...` — the verb dispatcher that `./visirl` runs after bootstrapping."""

from __future__ import annotations

import argparse
import sys

from visirl_ros2cli import bag, service, topic

def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="./visirl", description="visirl command-line tools")
    verbs = parser.add_subparsers(dest="verb", required=True, metavar="<verb>")
    topic.add_parser(verbs)
    bag.add_parser(verbs)
    service.add_parsers(verbs)
    from visirl_sim import record  # job verbs of the stage packages

    record.add_parsers(verbs)
    from visirl_planner.goals import add_goal_parser

    add_goal_parser(verbs)
    from visirl_bringup.eval_cli import add_parser as add_eval_parser

    add_eval_parser(verbs)
    from visirl_bringup.pipeline import add_parser as add_pipeline_parser
    from visirl_bringup.live import add_parser as add_launch_parser

    add_launch_parser(verbs)

    add_pipeline_parser(verbs)
    bench = verbs.add_parser("bench", help="benchmarks that print measured figures",
                             description="Benchmarks: each prints the figures it measures on this machine.")
    bench_verbs = bench.add_subparsers(dest="bench_verb", required=True, metavar="<sim|keypoints|precision|dynamics|mpc|irl|irl-curve|ablate|decisions|airl|paired|wrist|live|soak|scale|threads>")
    from visirl_dynamics.bench import add_bench_parser as add_dynamics_bench
    from visirl_perception.bench import add_bench_parser as add_keypoints_bench
    from visirl_bringup.bench import add_bench_parser as add_mpc_bench
    from visirl_bringup.bench import add_irl_bench_parser, add_irl_curve_bench_parser
    from visirl_bringup.bench_airl import add_airl_bench_parser
    from visirl_bringup.bench_paired import add_parser as add_paired_bench
    from visirl_bringup.bench_ablate import add_parser as add_ablate_bench
    from visirl_bringup.bench_decisions import add_parser as add_decisions_bench
    from visirl_bringup.bench_wrist import add_parser as add_wrist_bench
    from visirl_bringup.bench_live import add_parsers as add_live_benches
    from visirl_sim.bench import add_bench_parser
    from visirl_bringup.bench_scale import add_parsers as add_scale_benches

    add_bench_parser(bench_verbs)
    add_keypoints_bench(bench_verbs)
    add_dynamics_bench(bench_verbs)
    add_mpc_bench(bench_verbs)
    add_irl_bench_parser(bench_verbs)
    add_irl_curve_bench_parser(bench_verbs)
    add_ablate_bench(bench_verbs)
    add_decisions_bench(bench_verbs)
    add_airl_bench_parser(bench_verbs)
    add_paired_bench(bench_verbs)
    add_wrist_bench(bench_verbs)
    add_live_benches(bench_verbs)
    add_scale_benches(bench_verbs)
    train = verbs.add_parser("train", help="train a stage (keypoints, dynamics, irl, airl, and the fm / bc / replay "
                                           "baselines)",
                             description="Train a stage of the pipeline from recorded bags.")
    train_verbs = train.add_subparsers(dest="train_verb", required=True, metavar="<keypoints|dynamics|irl|airl|fm|bc|replay>")
    from visirl_dynamics.cli import add_train_parser as add_dynamics_train
    from visirl_perception.cli import add_train_parser
    from visirl_learning.cli import add_airl_parser, add_baseline_parsers
    from visirl_learning.cli import add_train_parser as add_irl_train

    add_train_parser(train_verbs)
    add_dynamics_train(train_verbs)
    add_irl_train(train_verbs)
    add_airl_parser(train_verbs)
    add_baseline_parsers(train_verbs)
    return parser


def _prepare_json_folder(args) -> str | None:
    """--json FILE of any verb: its folder is made before the work starts (not found missing after an hour of
    episodes); the problem as one line where it cannot be."""
    from pathlib import Path

    path = getattr(args, "json", None)
    if not isinstance(path, Path):
        return None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return f"--json {path}: cannot make its folder ({exc.strerror or exc})"
    if path.is_dir():
        return f"--json {path}: is a folder, not a file"
    return None


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # launch arguments (NAME:=VALUE) may also come after the options, as with ros2 launch
        if getattr(args, "verb", None) == "launch" and all(":=" in e and not e.startswith("-") for e in extra):
            args.launch_args = list(args.launch_args) + extra
        else:
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
    from visirl_ros2cli.common import install_sigterm, interrupted_status

    install_sigterm()  # SIGTERM unwinds like Ctrl-C: checkpoints and bags are closed by their `finally`
    problem = _prepare_json_folder(args)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 1
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt as exc:
        return interrupted_status(exc)


if __name__ == "__main__":
    sys.exit(main())
