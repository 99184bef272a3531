"""`./visirl train irl`: learn a cost from demonstrations by bi-level IRL."""

from __future__ import annotations

import functools
import sys
from pathlib import Path

from visirl_learning.config import IrlConfig
from visirl_compute.flags import add_config_flags, config_from_args


def _guarded(cmd):
    """A training command whose bad input (ValueError, and the library's BagError and CheckpointError) is one
    line `error: ...` on stderr and exit status 1, no traceback."""

    @functools.wraps(cmd)
    def guarded(args) -> int:
        from visirl_compute.checkpoint import CheckpointError
        from visirl_ros.bag import BagError

        try:
            return cmd(args)
        except (ValueError, BagError, CheckpointError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1

    return guarded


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
    p.add_argument("--calibration", nargs="*", default=[], type=Path,
                   help="further episode folders (e.g. exploration data) whose grasps calibrate the task_frame "
                        "cost's cube locator, beside the demos")
    p.add_argument("--out", required=True, type=Path, help="cost checkpoint to write (.safetensors)")
    p.add_argument("--no-resume", action="store_true", help="start afresh even if --out exists")
    add_config_flags(p, IrlConfig)
    p.set_defaults(func=cmd_train_irl)


@_guarded
def cmd_train_irl(args) -> int:
    from visirl_dynamics.data import load_sequences
    from visirl_dynamics.train import load_dynamics
    from visirl_dynamics.data import make_demo_batch
    from visirl_learning.irl import train_irl

    log = lambda text: print(f"note: {text}", file=sys.stderr)  # noqa: E731
    cfg = config_from_args(args, IrlConfig)
    dynamics = load_dynamics(args.dynamics)
    state = dynamics.cfg.state  # image keypoints, or the lifted 3D points
    demos = make_demo_batch(load_sequences(args.demos, args.keypoints), log=log, state=state)
    held = (make_demo_batch(load_sequences(args.held_out, args.keypoints), log=log, state=state)
            if args.held_out else None)
    calib = (make_demo_batch(load_sequences(args.calibration, args.keypoints), log=lambda _t: None, state=state)
             if args.calibration else None)
    if args.no_resume and args.out.exists():
        args.out.unlink()
    record = train_irl(dynamics, demos, args.out, cfg, held_out=held, calibration=calib,
                       data_info={"demos": [str(d) for d in args.demos], "keypoints": str(args.keypoints),
                                  "dynamics": str(args.dynamics),
                                  "calibration": [str(d) for d in args.calibration]})
    val = f", held-out {record['val_curve'][-1][1]:.4f}" if record["val_curve"] else ""
    print(f"irl ({cfg.cost}): {cfg.iterations} outer iterations on {len(demos.names)} demos in "
          f"{record.get('seconds', 0):.0f} s; IRL loss {record['initial_loss']:.4f} -> {record['final_loss']:.4f}"
          f"{val} -> {args.out} (+ {args.out.stem}_loss.png)")
    if "locator" in record:
        loc = record["locator"]
        print(f"cube locator: keypoint {loc['keypoint']}, {loc['episodes']} episodes, leave-one-out error "
              f"{loc['loo_error_cm']} cm")
    return 0


def _demo_inputs(p, out_help: str, dynamics: bool = False) -> None:
    """The inputs every baseline trainer takes: demo folders, the keypoint checkpoint (and dynamics), --out."""
    p.add_argument("--demos", nargs="+", required=True, type=Path, help="demonstration folders")
    p.add_argument("--keypoints", required=True, type=Path, help="keypoint checkpoint")
    if dynamics:
        p.add_argument("--dynamics", required=True, type=Path, help="dynamics checkpoint")
    p.add_argument("--out", required=True, type=Path, help=out_help)


def add_baseline_parsers(train_verbs) -> None:
    from visirl_learning.config import BcConfig, FmConfig, ReplayConfig

    p = train_verbs.add_parser("bc", help="behaviour cloning from the demonstrations (a reference)",
                               description="Behaviour cloning: keypoints + joints -> relative command, on the 5 Hz "
                                           "steps of the demonstrations.")
    _demo_inputs(p, "policy checkpoint to write (.safetensors)")
    add_config_flags(p, BcConfig)
    p.set_defaults(func=cmd_train_bc)
    p = train_verbs.add_parser("replay", help="conditioned demo replay: demo commands regressed on start keypoints",
                               description="Fit the open-loop reference: each demonstration's 5 Hz commands, "
                                           "regressed (ridge, chosen by leave-one-out) on its start keypoints.")
    _demo_inputs(p, "checkpoint to write (.safetensors)")
    add_config_flags(p, ReplayConfig)
    p.set_defaults(func=cmd_train_replay)
    p = train_verbs.add_parser("fm", help="feature-matching IRL (Abbeel & Ng) on the same keypoint features",
                               description="Apprenticeship learning by the projection method; writes a 'weighted' "
                                           "cost checkpoint the MPC uses like a learned one.")
    _demo_inputs(p, "cost checkpoint to write (.safetensors)", dynamics=True)
    add_config_flags(p, FmConfig)
    p.set_defaults(func=cmd_train_fm)


@_guarded
def cmd_train_bc(args) -> int:
    from visirl_dynamics.data import load_sequences
    from visirl_perception.train import load_detector
    from visirl_learning.baselines import train_bc
    from visirl_learning.config import BcConfig

    cfg = config_from_args(args, BcConfig)
    size = load_detector(args.keypoints).cfg.image_size
    record = train_bc(load_sequences(args.demos, args.keypoints, all_phases=True), args.out, cfg, size)
    print(f"bc: {cfg.iterations} steps on {record['samples']} samples in {record['seconds']:.0f} s, loss "
          f"{record['curve'][0][1]:.3f} -> {record['curve'][-1][1]:.3f} -> {args.out}")
    return 0


@_guarded
def cmd_train_replay(args) -> int:
    from visirl_dynamics.data import load_sequences
    from visirl_learning.baselines import fit_replay
    from visirl_learning.config import ReplayConfig

    cfg = config_from_args(args, ReplayConfig)
    record = fit_replay(load_sequences(args.demos, args.keypoints), args.out, cfg)
    lam = str(record["ridge"])
    print(f"replay: {record['demos']} demos x {record['steps']} steps, ridge {record['ridge']:g} (leave-one-out "
          f"arm command error {record['loo_grasp_command_error_rad'][lam]:.3f} rad at the grasp, "
          f"{record['loo_command_error_rad'][lam]:.3f} rad over the trajectory) -> {args.out}")
    return 0


@_guarded
def cmd_train_fm(args) -> int:
    from visirl_dynamics.data import load_sequences
    from visirl_dynamics.train import load_dynamics
    from visirl_learning.baselines import train_fm
    from visirl_learning.config import FmConfig
    from visirl_dynamics.data import make_demo_batch

    cfg = config_from_args(args, FmConfig)
    dynamics = load_dynamics(args.dynamics)
    demos = make_demo_batch(load_sequences(args.demos, args.keypoints),
                            log=lambda t: print(f"note: {t}", file=sys.stderr))
    record = train_fm(dynamics, demos, args.out, cfg)
    print(f"fm: {cfg.iterations} iterations in {record['seconds']:.0f} s; IRL loss of its cost "
          f"{record['curve'][0][1]:.4f} -> {record['curve'][-1][1]:.4f} -> {args.out}")
    return 0


def add_airl_parser(train_verbs) -> None:
    from visirl_learning.config import AirlConfig

    p = train_verbs.add_parser(
        "airl", help="AIRL with TD-MPC: a reward learned adversarially, a TD-MPC agent trained in the simulator",
        description="Train a TD-MPC agent (world model + MPPI) in the simulator on the reward of a transition "
                    "discriminator (expert vs agent), from the demonstrations (they seed and are oversampled in "
                    "the replay buffer; the prior is behaviour-cloned on them). Inputs: detector keypoints and "
                    "joints. --reward privileged is the reference run with a dense reward from the simulator's "
                    "poses. Resumes from --out if it holds a checkpoint; --minutes is the total over all runs.")
    p.add_argument("--demos", nargs="+", required=True, type=Path, help="demonstration folders (./visirl demos)")
    p.add_argument("--keypoints", required=True, type=Path, help="keypoint checkpoint")
    p.add_argument("--out", required=True, type=Path,
                   help="folder (e.g. the pipeline's models folder): NAME.safetensors (the agent), "
                        "NAME_buffer.safetensors, NAME.json, NAME_curves.png")
    p.add_argument("--name", default="airl",
                   help="file stem (default %(default)s; airl_privileged for the reference run: `./visirl eval "
                        "--policy airl:privileged` finds it)")
    p.add_argument("--no-resume", action="store_true", help="start afresh even if --out holds a checkpoint")
    p.add_argument("--agent", nargs="*", default=[], metavar="FIELD=VALUE",
                   help="TdmpcConfig fields (latent_dim=64 num_samples=128 ...; see visirl_learning.tdmpc)")
    p.add_argument("--discriminator", nargs="*", default=[], metavar="FIELD=VALUE",
                   help="DiscriminatorConfig fields (form=gail grad_penalty=10 ...)")
    p.add_argument("--actions", nargs="*", default=[], metavar="FIELD=VALUE",
                   help="ActionConfig fields (step_m=0.08 ...; see visirl_description.actions)")
    p.add_argument("--observation", nargs="*", default=[], metavar="FIELD=VALUE",
                   help="ObservationConfig fields (default: relative features with mirrored demos; 'keypoints=true joints=true mirror=false' gives the raw keypoints and joints as well; see visirl_learning.agent_env)")
    p.add_argument("--sim", nargs="*", default=[], metavar="FIELD=VALUE",
                   help="SimConfig fields beyond the detector's image size and views (as the pipeline's sim list)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_config_flags(p, AirlConfig)
    p.set_defaults(func=cmd_train_airl)


@_guarded
def cmd_train_airl(args) -> int:
    import dataclasses

    from visirl_compute.configs import parse_assignments
    from visirl_learning.agent_env import panda_setup
    from visirl_learning.airl import train_airl

    cfg, agent_cfg, disc_cfg, action_cfg, obs_cfg = _airl_configs(args)
    make_env, demos, _, meta = panda_setup(args.demos, args.keypoints, action_cfg, cfg.episode_steps,
                                           parse_assignments(args.sim, "--sim"), progress=not args.quiet,
                                           obs_cfg=obs_cfg)
    record = train_airl(make_env, demos, args.out, cfg, agent_cfg, disc_cfg, dataclasses.asdict(action_cfg), meta,
                        resume=not args.no_resume, progress=not args.quiet, name=args.name)
    print(_airl_summary(record, cfg.reward, args.out, args.name))
    return 0


def _airl_configs(args):
    """The configs of `train airl` from its flags: AirlConfig, TdmpcConfig, DiscriminatorConfig (the agent's
    discount unless given), ActionConfig, ObservationConfig."""
    from visirl_compute.configs import from_mapping, parse_assignments
    from visirl_description.actions import ActionConfig
    from visirl_learning.agent_env import ObservationConfig
    from visirl_learning.airl import AirlConfig
    from visirl_learning.discriminator import DiscriminatorConfig
    from visirl_learning.tdmpc import TdmpcConfig

    cfg = config_from_args(args, AirlConfig)
    agent_cfg = from_mapping(TdmpcConfig, parse_assignments(args.agent, "--agent"))
    disc_cfg = from_mapping(DiscriminatorConfig, {"discount": agent_cfg.discount,
                                                  **parse_assignments(args.discriminator, "--discriminator")})
    action_cfg = from_mapping(ActionConfig, parse_assignments(args.actions, "--actions"))
    obs_cfg = from_mapping(ObservationConfig, parse_assignments(args.observation, "--observation"))
    return cfg, agent_cfg, disc_cfg, action_cfg, obs_cfg


def _airl_summary(record: dict, reward: str, out: Path, name: str) -> str:
    """The line `train airl` ends with: decisions, episodes, time, the last evaluation, the files written."""
    last = record["evals"][-1] if record["evals"] else None
    score = (f"; success {last['successes']}/{last['episodes']} on the evaluation seeds, plan p95 "
             f"{last['plan_ms_p95']:.0f} ms" if last else "")
    return (f"airl ({reward}): {record['step']} decisions, {record['episodes']} episodes in "
            f"{record['seconds'] / 60:.1f} min{score} -> {out}/{name}.safetensors (+ {name}_curves.png, "
            f"{name}.json)")
