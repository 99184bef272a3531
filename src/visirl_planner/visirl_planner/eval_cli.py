"""`./visirl eval`: success rate of a policy on held-out scenes, with bags and figures on request."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from visirl_planner.config import LEARNABLE_COSTS

TOPICS = {"/camera/image_raw": "sensor_msgs/msg/Image", "/joint_states": "sensor_msgs/msg/JointState",
          "/visirl/privileged": "visirl_msgs/msg/PrivilegedState", "/visirl/episode": "visirl_msgs/msg/EpisodeStatus",
          "/joint_commands": "std_msgs/msg/Float64MultiArray"}


class EpisodeBags:
    """Writes each evaluated episode as a bag like `./visirl demos` does (same topics, privileged poses
    included), plus DIR/episodes.yaml, so visirl_sim.dataset reads them and success can be re-checked."""

    def __init__(self, out: Path, policy: str, sim, first_seed: int):
        from rclpy.serialization import serialize_message  # serialisation only: no node, no context
        from std_msgs.msg import Float64MultiArray

        from visirl_msgs.msg import EpisodeStatus
        from visirl_sim.messages import joint_state_msg, privileged_msg
        from visirl_tools.bag import BagWriter
        from visirl_tools.convert import ns_to_stamp, rgb_to_image_msg

        self.serialize = serialize_message
        self._types = (Float64MultiArray, EpisodeStatus, joint_state_msg, privileged_msg, BagWriter, ns_to_stamp,
                       rgb_to_image_msg)
        self.out, self.policy, self.sim = out, policy, sim
        out.mkdir(parents=True, exist_ok=True)
        self.index = eval_index(policy, sim, first_seed)
        self.writer = None
        self.current = -1

    def __call__(self, env, obs, outcome, command, episode: int) -> None:
        (Float64MultiArray, EpisodeStatus, joint_state_msg, privileged_msg, BagWriter, ns_to_stamp,
         rgb_to_image_msg) = self._types  # imported once, in __init__: this runs at every control step
        if episode != self.current:
            self.close_episode()
            self.current = episode
            self.name = f"eval_{episode:03d}"
            self.writer = BagWriter(self.out / self.name)
            for topic, type_name in TOPICS.items():
                self.writer.add_topic(topic, type_name)
            self.seed, self.t0 = env.seed, time.monotonic()
        # Lockstep convention of the recorder: command k answers step k, so the command that produced this
        # observation (None with the initial one) is the previous step's answer: images 0..N, commands 0..N-1.
        ns = int(round(obs.step * 1e9 / self.sim.control_hz)) + episode * 10**12
        stamp = ns_to_stamp(ns)
        img = rgb_to_image_msg(obs.rgb)
        js = joint_state_msg(obs.joint_position, obs.joint_velocity, obs.joint_effort)
        pv = privileged_msg(env.privileged())
        st = EpisodeStatus(episode=episode, seed=int(env.seed), step=int(obs.step), phase="policy",
                           done=bool(outcome.done), success=bool(outcome.success), reason=outcome.reason)
        for m in (img, js, pv, st):
            m.header.stamp = stamp
        img.header.frame_id = "camera"
        for topic, m in (("/camera/image_raw", img), ("/joint_states", js), ("/visirl/privileged", pv),
                         ("/visirl/episode", st)):
            self.writer.write(topic, ns, self.serialize(m))
        if command is not None:
            self.writer.write("/joint_commands", ns, self.serialize(Float64MultiArray(data=list(map(float, command)))))
        self.last = (int(obs.step), bool(outcome.success), outcome.reason)

    def close_episode(self) -> None:
        if self.writer is None:
            return
        self.writer.close()
        steps, success, reason = self.last
        self.index["episodes"].append({"index": self.current, "seed": int(self.seed), "steps": steps,
                                       "success": success, "reason": reason, "bag": self.name,
                                       "seconds": round(time.monotonic() - self.t0, 3)})
        self.writer = None

    def finish(self) -> None:
        from visirl_sim.record import write_episodes_index

        self.close_episode()
        write_episodes_index(self.out, self.index)


def eval_index(policy: str, sim, first_seed: int, episodes: list | None = None) -> dict:
    """The episodes.yaml of a folder of evaluation bags (in process or through the graph)."""
    return {"kind": "eval", "policy": policy, "image_size": sim.image_size, "storage": "mcap",
            "first_seed": first_seed, "control_hz": sim.control_hz, "learning_hz": sim.learning_hz,
            "episodes": episodes or []}


def success_from_bag(path: Path, sim, settle: int = 5) -> bool:
    """The success predicate recomputed from a bag's privileged poses alone: over the last `settle` control
    steps the small cube rests on the big cube, inside its footprint, with the fingers open (released)."""
    from visirl_sim.dataset import load_episode

    ep = load_episode(path, rate_hz=None, control_hz=sim.control_hz)
    pos = ep.small_cube[-settle:, :3]
    if len(pos) < settle:
        return False
    half = sim.big_cube_size / 2
    on_top = pos[:, 2] > sim.big_cube_size + sim.small_cube_size / 2 - 0.01
    inside = (np.abs(pos[:, 0] - sim.big_cube_xy[0]) <= half) & (np.abs(pos[:, 1] - sim.big_cube_xy[1]) <= half)
    # at rest: mean speed between consecutive steps of the streak (the sim checks instantaneous velocity)
    speed = np.concatenate([[0.0], np.linalg.norm(np.diff(pos, axis=0), axis=1) * sim.control_hz])
    released = (ep.finger_opening[-settle:] > sim.small_cube_size + 0.005) | \
        (np.linalg.norm(ep.gripper[-settle:, :3] - ep.small_cube[-settle:, :3], axis=1) > 0.06)
    return bool(np.all(on_top & inside & (speed < 0.02) & released))


def add_parser(verbs) -> None:
    from visirl_planner.config import MpcConfig
    from visirl_tools.cli.flags import add_config_flags

    p = verbs.add_parser("eval", help="closed-loop success of a policy on held-out scenes",
                         description=__doc__.split("\n\n")[0] + " Policies: expert, bc, replay, fm, irl:<cost>.")
    p.add_argument("--policy", required=True,
                   help=f"expert | bc | replay | fm | irl:<cost> ({', '.join(LEARNABLE_COSTS)})")
    p.add_argument("--models", type=Path, default=Path("runs/pipeline/models"),
                   help="folder with keypoints.safetensors, dynamics.safetensors, bc.safetensors, replay.safetensors, "
                        "fm.safetensors, "
                        "irl_<cost>.safetensors (default %(default)s)")
    p.add_argument("--demos", type=Path, default=Path("runs/pipeline/data/demos"),
                   help="demonstrations the MPC policies take their relative goal from (default %(default)s)")
    p.add_argument("--episodes", type=int, default=100, help="number of scenes (default %(default)s)")
    p.add_argument("--seed", type=int, default=20000, help="first scene seed; held out: demos use 0.., exploration "
                                                           "1000.. (default %(default)s)")
    p.add_argument("--json", type=Path, help="write the figures to this JSON file")
    p.add_argument("--record", type=Path, help="write every rollout as a bag into this (new) folder")
    p.add_argument("--figures", type=Path, help="write a frame strip PNG and a rollout GIF of the first episode here")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads of the in-process policy (default %(default)s, as mpc_node; on a 2-core "
                        "machine two evaluations side by side beat one with 2 threads)")
    p.add_argument("--ros", action="store_true",
                   help="run through the ROS graph: sim_node (lockstep), keypoint_node and mpc_node (or expert_node) "
                        "as processes, in a ROS domain of their own (policies expert, fm, irl:<cost>)")
    add_config_flags(p, MpcConfig, exclude=("seed",))
    p.set_defaults(func=cmd_eval)


def mpc_config(args, policy: str):
    """The MpcConfig of an evaluation: the flags given, over the policy's defaults (for irl:task_frame the
    pipeline's `task_frame_mpc`: it needs a larger planner budget than MpcConfig's defaults)."""
    from dataclasses import asdict

    from visirl_planner.pipeline import PipelineConfig
    from visirl_tools.configs import from_mapping

    base = PipelineConfig().mpc_for(policy)
    given = {k.split(".", 1)[1]: v for k, v in vars(args).items() if k.startswith("MpcConfig.") and v is not None}
    return from_mapping(type(base), {**asdict(base), **given})


def make_policy(name: str, models: Path, demos: Path, mpc_cfg, sim, detector=None):
    """The policy `name` from the models folder; `detector`: the keypoint detector if already loaded."""
    from visirl_planner.evaluate import BcPolicyRunner, ExpertPolicy, MpcPolicy

    if name == "expert":
        return ExpertPolicy(sim)
    if detector is None:
        from visirl_perception.train import load_detector

        detector = load_detector(models / "keypoints.safetensors")
    if name == "bc":
        from visirl_planner.baselines import load_bc

        return BcPolicyRunner(detector, load_bc(models / "bc.safetensors"))
    if name == "replay":
        from visirl_planner.baselines import load_replay
        from visirl_planner.evaluate import ReplayPolicy

        return ReplayPolicy(detector, load_replay(models / "replay.safetensors"))
    if name == "fm" or name.startswith("irl:"):
        from visirl_dynamics.data import load_sequences
        from visirl_dynamics.train import load_dynamics
        from visirl_planner.irl import load_cost, make_demo_batch

        path = models / ("fm.safetensors" if name == "fm" else f"irl_{name[4:]}.safetensors")
        cost = load_cost(path)
        dynamics = load_dynamics(models / "dynamics.safetensors")
        batch = make_demo_batch(load_sequences([demos], models / "keypoints.safetensors", progress=False),
                                log=lambda _t: None)
        return MpcPolicy(name, detector, dynamics, cost, batch.z, mpc_cfg, batch.q, batch.u)
    raise ValueError(f"unknown policy {name!r} (expert, bc, replay, fm, irl:<cost>)")


def cmd_eval(args) -> int:
    from visirl_planner.evaluate import frame_strip, run_episodes, summarize, write_gif
    from visirl_sim.config import SimConfig
    from visirl_tools.bag import BagError
    from visirl_tools.checkpoint import CheckpointError

    if args.ros and args.policy in ("bc", "replay"):
        print(f"error: --ros: {args.policy} has no node; --ros runs expert, fm and irl:<cost>", file=sys.stderr)
        return 1
    if args.episodes < 1 or args.threads < 1:
        print("error: --episodes and --threads must be >= 1", file=sys.stderr)
        return 1
    import torch

    torch.set_num_threads(args.threads)

    learnable = sorted(LEARNABLE_COSTS)
    if args.policy not in ("expert", "bc", "replay", "fm") and not (args.policy.startswith("irl:") and args.policy[4:] in learnable):
        print(f"error: unknown policy {args.policy!r} (expert, bc, replay, fm, irl:<cost> with cost one of "
              f"{', '.join(learnable)})", file=sys.stderr)
        return 1
    if args.record and args.record.exists() and any(args.record.iterdir()):
        print(f"error: {args.record}: exists and is not empty", file=sys.stderr)
        return 1
    try:
        mpc_cfg = mpc_config(args, args.policy)
        detector = None
        if args.policy != "expert":
            from visirl_perception.train import load_detector, sim_config_for

            detector = load_detector(args.models / "keypoints.safetensors")
        # The scenes are rendered as the detector was trained: its image size, views and cameras.
        sim = SimConfig(image_size=64) if detector is None else sim_config_for(detector)
        policy = make_policy(args.policy, args.models, args.demos, mpc_cfg, sim, detector)
    except (ValueError, BagError, CheckpointError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    seeds = range(args.seed, args.seed + args.episodes)
    t0 = time.monotonic()
    if args.ros:
        from visirl_planner.ros_eval import run_episodes_ros, write_index

        if args.figures:
            print("note: --figures is written by the in-process evaluation only; ignored with --ros", file=sys.stderr)
            args.figures = None
        if args.record:
            args.record.mkdir(parents=True, exist_ok=True)
        try:
            results, seconds = run_episodes_ros(args.policy, args.models, getattr(policy, "demos_z", None), mpc_cfg,
                                                sim, seeds, record=args.record, demos_q=getattr(policy, "demos_q", None),
                                                demos_u=getattr(policy, "demos_u", None))
        except (RuntimeError, ValueError, BagError, CheckpointError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        bags = None
        if args.record:
            write_index(args.record, args.policy, sim, args.seed, results, seconds)
            bag_names = [f"eval_{i:03d}" for i in range(len(results))]
    else:
        bags = EpisodeBags(args.record, args.policy, sim, args.seed) if args.record else None
        frames: list = [] if args.figures else None
        results = run_episodes(policy, seeds, sim, recorder=bags, frames_of_first=frames)
        if bags is not None:
            bags.finish()
            bag_names = [e["bag"] for e in bags.index["episodes"]]
    summary = summarize(results)
    summary.update(policy=args.policy, first_seed=args.seed, seconds=round(time.monotonic() - t0, 1),
                   through="ROS graph" if args.ros else "in process")
    if args.record:
        rechecked = [success_from_bag(args.record / name, sim) for name in bag_names]
        summary["rechecked_from_bags"] = int(sum(rechecked))
        summary["recheck_agrees"] = rechecked == [r.success for r in results]
    if args.figures:
        args.figures.mkdir(parents=True, exist_ok=True)
        tag = args.policy.replace(":", "_")
        frame_strip(frames, args.figures / f"{tag}_frames.png", title=f"{args.policy}, seed {args.seed}")
        write_gif(frames, args.figures / f"{tag}_rollout.gif")
    lo, hi = summary["ci95"]
    print(f"eval {args.policy}: {summary['successes']}/{summary['episodes']} successful "
          f"({100 * summary['success_rate']:.0f} %, 95 % CI {100 * lo:.0f}-{100 * hi:.0f} %), cube to target "
          f"{summary['final_distance_cm_median']} cm median, {summary['episode_steps_mean']} steps mean; stages: "
          + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in summary["stages"].items())
          + f" (gripper to cube {summary['min_gripper_to_cube_cm_median']} cm at closest, median); "
          + f"{summary['seconds']} s ({summary['through']})"
          + (f"; re-checked from bags: {summary['rechecked_from_bags']} successful" if args.record else ""))
    if args.json:
        args.json.write_text(json.dumps({"summary": summary, "episodes": [r.__dict__ for r in results]}, indent=1))
    return 0
