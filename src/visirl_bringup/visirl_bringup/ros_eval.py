"""`./visirl eval --ros`: the same closed-loop evaluation, but through the ROS graph.

Each node runs as its own process, as on a robot: sim_node (lockstep: it steps when the policy's command for the
current step arrives, so the loop runs at full speed and every step is decided), and either expert_node, or
keypoint_node + mpc_node (step_mode sim_steps: keypoints from the camera image, a 5 Hz decision ramped over the
30 Hz steps, as in process). This process only orchestrates: it resets the simulator to each held-out seed
through /sim/reset, scores the episode from /visirl/episode and /visirl/privileged, and records bags when asked
(the same bags as `./visirl demos`). All of it in a ROS domain of its own, on loopback.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from visirl_bringup.evaluate import EpisodeResult, StageTracker, cube_to_target

ROS_POLICIES = ("expert", "fm", "irl:<cost>")


def _positions(msg) -> dict[str, np.ndarray]:
    return {n: np.array([p.position.x, p.position.y, p.position.z]) for n, p in zip(msg.names, msg.poses)}


def run_episodes_ros(policy: str, models: Path, demos_z, mpc_cfg, sim, seeds, record: Path | None = None,
                     progress: bool = True, startup_timeout: float = 90.0,
                     episode_timeout: float = 600.0, demos_q=None, demos_u=None
                     ) -> tuple[list[EpisodeResult], list[float]]:
    """One episode per seed through the live graph: (EpisodeResult as the in-process `run_episodes` gives,
    seconds per episode). RuntimeError (one line) when a node does not come up or exits, or an episode does not
    finish in time. demos_z: the demonstrations' keypoints (D, T, K, 3) mpc_node takes its goal from (None for
    the expert), with their joints demos_q (D, T, 9) and commands demos_u (D, T, 8) where known."""
    from dataclasses import asdict

    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray
    from tqdm import tqdm

    from visirl_bringup.policy_registry import agent_checkpoint, is_agent
    from visirl_msgs.msg import EpisodeStatus, PrivilegedState
    from visirl_msgs.srv import ResetEpisode
    from visirl_sim.record import TOPICS, Recorder
    from visirl_ros.processes import check_alive, executable, launched
    from visirl_ros.ros_args import ros_args
    from visirl_ros.ros_env import session_domain_id
    from visirl_ros.node import private_node, spin_until, synced_subscriptions

    seeds = [int(s) for s in seeds]
    domain = session_domain_id(os.getpid() + 53)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    expert = policy == "expert"
    # The safety net of lockstep: a command lost in transit makes the simulator step anyway after 2 s (logged by
    # sim_node) instead of waiting for ever. A decision takes milliseconds, so it never fires otherwise.
    # Stop at done: after the end step the simulator waits for the reset, so the policy's answer to that step
    # (still in flight when the episode ends) cannot step the next episode.
    sim_params = {"mode": "lockstep", "lockstep_timeout": 2.0, "lockstep_wait_subscribers": 2 if expert else 1,
                  "lockstep_stop_at_done": True, "seed": seeds[0], "image_size": sim.image_size,
                  "max_steps": sim.max_steps, **_non_default_fields(sim)}
    commands = [[executable("visirl_sim", "sim_node"), *ros_args(sim_params)]]
    with tempfile.TemporaryDirectory(prefix="visirl_eval_ros_") as tmp:
        if expert:
            commands.append([executable("visirl_sim", "expert_node")])
            ready_topics = {"/joint_states": 2, "/visirl/episode": 2, "/visirl/privileged": 2}
        elif is_agent(policy):
            commands.append([executable("visirl_perception", "keypoint_node"),
                             *ros_args({"checkpoint": str(models / "keypoints.safetensors"), "threads": 1})])
            commands.append([executable("visirl_learning", "agent_node"),
                             *ros_args({"checkpoint": str(agent_checkpoint(policy, models)), "threads": 1})])
            ready_topics = {"/joint_states": 2, "/visirl/episode": 2, "/camera/image_raw": 2, "/keypoints": 1}
        else:
            from visirl_planner.goals import save_goal

            kp_ckpt = models / "keypoints.safetensors"
            goal = save_goal(Path(tmp) / "goal.npz", demos_z, sim.image_size, source="demonstrations",
                             joints=demos_q, commands=demos_u)
            cost = models / ("fm.safetensors" if policy == "fm" else f"irl_{policy[4:]}.safetensors")
            mpc_params = {k: v for k, v in asdict(mpc_cfg).items() if not isinstance(v, (list, tuple)) or v}
            if mpc_cfg.uses_wrist:  # the wrist camera's calibration, as sim_node renders it
                mpc_params.update(wrist_fov_deg=float(sim.wrist_fov_deg), wrist_offset=[float(v) for v in sim.wrist_offset])
            commands.append([executable("visirl_perception", "keypoint_node"),
                             *ros_args({"checkpoint": str(kp_ckpt), "threads": 1})])
            commands.append([executable("visirl_planner", "mpc_node"),
                             *ros_args({**mpc_params, "dynamics": str(models / "dynamics.safetensors"),
                                        "cost_checkpoint": str(cost), "goal": str(goal), "goal_mode": "relative",
                                        "step_mode": "sim_steps", "threads": 1})])
            ready_topics = {"/joint_states": 2, "/visirl/episode": 2, "/camera/image_raw": 2, "/keypoints": 1}
            if mpc_cfg.uses_wrist:
                ready_topics["/wrist_camera/image_raw"] = 1
        results: list[EpisodeResult] = []
        seconds: list[float] = []
        with launched(commands, env) as procs, private_node(f"_visirl_eval_{os.getpid()}", domain) as (node, ex):
            rec = Recorder(node, "mcap")
            steps: list = []  # (status, privileged) of the current episode's steps, paired by stamp
            qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
            synced_subscriptions(node, [(EpisodeStatus, "/visirl/episode"), (PrivilegedState, "/visirl/privileged")],
                                 lambda st, pv: steps.append((st, pv)), qos)
            commands_seen = [0]  # the policy answers every step with one command (the expert: until it is done)

            def on_command(_msg) -> None:
                commands_seen[0] += 1

            node.create_subscription(Float64MultiArray, "/joint_commands", on_command, qos)
            if not spin_until(ex, lambda: check_alive(procs) and rec.reset_client.service_is_ready()
                              and node.count_publishers("/joint_commands") > 0
                              and all(node.count_subscribers(t) >= n for t, n in ready_topics.items())
                              and rec.matched([t for t in TOPICS if t != "/clock"
                                               and (expert or t != "/visirl/expert_phase")]),
                              startup_timeout):
                raise RuntimeError(f"the evaluation graph did not come up within {startup_timeout:g} s")
            bar = tqdm(seeds, desc=f"eval {policy} (ROS graph)", unit="ep", disable=not progress, file=sys.stderr)
            try:
                for i, seed in enumerate(bar):
                    t0 = time.monotonic()
                    if record is not None:
                        rec.open(record / f"eval_{i:03d}")
                    steps.clear()
                    commands_seen[0] = 0
                    rec.phase = ""
                    future = rec.reset_client.call_async(ResetEpisode.Request(seed=seed))
                    if not spin_until(ex, future.done, 30.0) or not future.result().success:
                        raise RuntimeError(f"reset to seed {seed} failed")
                    episode = future.result().episode

                    def mine(episode=episode) -> list:
                        return [(st, pv) for st, pv in steps if st.episode == episode]

                    def finished(mine=mine) -> bool:
                        check_alive(procs)
                        got = mine()
                        # The expert stops commanding once done (the sim's outcome is final by then). Its phase
                        # counts from step 2 on: a 'done' of the last episode may still be in flight at step 0.
                        return bool(got) and (got[-1][0].done or (expert and rec.phase == "done"
                                                                  and got[-1][0].step >= 2))

                    if not spin_until(ex, finished, episode_timeout):
                        raise RuntimeError(f"episode with seed {seed} did not finish within {episode_timeout:g} s")
                    # Quiet before the next reset: the policy's answer to the last step has been sent (so the
                    # simulator has it too and, stopped at done, ignores it).
                    spin_until(ex, lambda mine=mine: commands_seen[0] >= len(mine())
                               or (expert and rec.phase == "done"), 2.0)
                    if record is not None:
                        spin_until(ex, lambda: time.monotonic() - rec.last_rx > 0.15, 5.0)  # drain, then close
                        rec.close()
                    got = mine()
                    end = next((k for k, (st, _pv) in enumerate(got) if st.done), len(got) - 1)
                    target = _positions(got[0][1])["big_cube"][:2]  # where this episode's target stands
                    tracker = StageTracker(sim, target)
                    for _st, pv in got[: end + 1]:
                        pos = _positions(pv)
                        tracker.update(pos["gripper"], pos["small_cube"])
                    st, pv = got[end]
                    results.append(EpisodeResult(seed, bool(st.success), int(st.step),
                                                 cube_to_target(_positions(pv)["small_cube"], sim, target),
                                                 st.reason, [], target_xy=[round(float(v), 4) for v in target],
                                                 **tracker.fields()))
                    seconds.append(round(time.monotonic() - t0, 3))
                    bar.set_postfix(success=sum(r.success for r in results), s=seconds[-1])
            finally:
                bar.close()
                if rec.bag is not None:
                    rec.close()
    return results, seconds


def write_index(record: Path, policy: str, sim, first_seed: int, results: list[EpisodeResult],
                seconds: list[float]) -> None:
    """DIR/episodes.yaml for bags recorded through the graph, as the in-process evaluation writes it."""
    from visirl_bringup.bags import eval_index
    from visirl_sim.record import write_episodes_index

    episodes = [{"index": i, "seed": r.seed, "steps": r.steps, "success": r.success, "reason": r.reason,
                 "bag": f"eval_{i:03d}", "seconds": t} for i, (r, t) in enumerate(zip(results, seconds))]
    write_episodes_index(record, eval_index(policy, sim, first_seed, episodes))


def _non_default_fields(sim) -> dict:
    """The SimConfig fields of `sim` that differ from the defaults (cameras, views, ...), as ROS parameters."""
    from visirl_sim.config import SimConfig
    from visirl_compute.configs import to_dict

    mine, default = to_dict(sim), to_dict(SimConfig())
    return {k: v for k, v in mine.items() if v != default[k] and k not in ("image_size", "max_steps")}
