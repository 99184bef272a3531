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
    from visirl_ros.node import private_node
    from visirl_ros.processes import launched
    from visirl_ros.ros_env import claimed_domain

    seeds = [int(s) for s in seeds]
    with claimed_domain() as domain, tempfile.TemporaryDirectory(prefix="visirl_eval_ros_") as tmp:
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
        commands, ready_topics = _graph(policy, models, (demos_z, demos_q, demos_u), mpc_cfg, sim, seeds[0], Path(tmp))
        with launched(commands, env) as procs, private_node(f"_visirl_eval_{os.getpid()}", domain) as (node, ex):
            graph = _EvalGraph(node, ex, procs, expert=policy == "expert")
            graph.wait_until_up(ready_topics, startup_timeout)
            return graph.run_episodes(policy, seeds, sim, record, progress, episode_timeout)


def _graph(policy: str, models: Path, demos: tuple, mpc_cfg, sim, seed: int, tmp: Path) -> tuple[list, dict]:
    """The node processes' command lines (sim_node first), and how many subscribers each topic must have before
    the first reset. `demos`: (keypoints, joints, commands) of the demonstrations, mpc_node's goal."""
    from visirl_bringup.policy_registry import is_agent

    sim_node = _sim_node(sim, seed, expert=policy == "expert")
    if policy == "expert":
        from visirl_ros.processes import executable

        return [sim_node, [executable("visirl_sim", "expert_node")]], {"/joint_states": 2, "/visirl/episode": 2,
                                                                        "/visirl/privileged": 2}
    ready_topics = {"/joint_states": 2, "/visirl/episode": 2, "/camera/image_raw": 2, "/keypoints": 1}
    if is_agent(policy):
        return [sim_node, _keypoint_node(models, sim.render_depth), _agent_node(policy, models)], ready_topics
    if mpc_cfg.uses_wrist:
        ready_topics["/wrist_camera/image_raw"] = 1
    mpc_node = _mpc_node(policy, models, demos, mpc_cfg, sim, tmp)
    return [sim_node, _keypoint_node(models, sim.render_depth), mpc_node], ready_topics


def _sim_node(sim, seed: int, expert: bool) -> list[str]:
    """sim_node in lockstep, from the first seed, on the evaluation's SimConfig."""
    from visirl_ros.processes import executable
    from visirl_ros.ros_args import ros_args

    # The safety net of lockstep: a command lost in transit makes the simulator step anyway after 2 s (logged by
    # sim_node) instead of waiting for ever. A decision takes milliseconds, so it never fires otherwise.
    # Stop at done: after the end step the simulator waits for the reset, so the policy's answer to that step
    # (still in flight when the episode ends) cannot step the next episode.
    params = {"mode": "lockstep", "lockstep_timeout": 2.0, "lockstep_wait_subscribers": 2 if expert else 1,
              "lockstep_stop_at_done": True, "seed": seed, "image_size": sim.image_size,
              "max_steps": sim.max_steps, **_non_default_fields(sim)}
    return [executable("visirl_sim", "sim_node"), *ros_args(params)]


def _keypoint_node(models: Path, depth: bool = False) -> list[str]:
    """keypoint_node on the models' detector; with `depth` it lifts the keypoints with the RGB-D camera's depth."""
    from visirl_ros.processes import executable
    from visirl_ros.ros_args import ros_args

    return [executable("visirl_perception", "keypoint_node"),
            *ros_args({"checkpoint": str(models / "keypoints.safetensors"), "threads": 1, "use_depth": bool(depth)})]


def _agent_node(policy: str, models: Path) -> list[str]:
    from visirl_ros.processes import executable
    from visirl_ros.ros_args import ros_args

    from visirl_bringup.policy_registry import agent_checkpoint

    return [executable("visirl_learning", "agent_node"),
            *ros_args({"checkpoint": str(agent_checkpoint(policy, models)), "threads": 1})]


def _mpc_node(policy: str, models: Path, demos: tuple, mpc_cfg, sim, tmp: Path) -> list[str]:
    """mpc_node with the policy's cost, and the goal file (written into `tmp`) from the demonstrations."""
    from dataclasses import asdict

    from visirl_planner.goals import save_goal
    from visirl_ros.processes import executable
    from visirl_ros.ros_args import ros_args

    demos_z, demos_q, demos_u = demos
    goal = save_goal(tmp / "goal.npz", demos_z, sim.image_size, source="demonstrations", joints=demos_q,
                     commands=demos_u)
    cost = models / ("fm.safetensors" if policy == "fm" else f"irl_{policy[4:]}.safetensors")
    params = {k: v for k, v in asdict(mpc_cfg).items() if not isinstance(v, (list, tuple)) or v}
    if mpc_cfg.uses_wrist:  # the wrist camera's calibration, as sim_node renders it
        params.update(wrist_fov_deg=float(sim.wrist_fov_deg), wrist_offset=[float(v) for v in sim.wrist_offset])
    return [executable("visirl_planner", "mpc_node"),
            *ros_args({**params, "dynamics": str(models / "dynamics.safetensors"), "cost_checkpoint": str(cost),
                       "goal": str(goal), "goal_mode": "relative", "step_mode": "sim_steps", "threads": 1})]


class _EvalGraph:
    """This process's side of the evaluation graph: the recorder (the /sim/reset client, the bags), each step's
    status and privileged state paired by stamp, and a count of the policy's commands."""

    def __init__(self, node, ex, procs, expert: bool):
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Float64MultiArray
        from visirl_ros.node import synced_subscriptions
        from visirl_sim.record import Recorder

        from visirl_msgs.msg import EpisodeStatus, PrivilegedState

        self.node, self.ex, self.procs, self.expert = node, ex, procs, expert
        self.rec = Recorder(node, "mcap")
        self.steps: list = []  # (status, privileged) of the current episode's steps, paired by stamp
        self.commands = 0  # the policy answers every step with one command (the expert: until it is done)
        qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
        synced_subscriptions(node, [(EpisodeStatus, "/visirl/episode"), (PrivilegedState, "/visirl/privileged")],
                             lambda st, pv: self.steps.append((st, pv)), qos)
        node.create_subscription(Float64MultiArray, "/joint_commands", self._on_command, qos)

    def _on_command(self, _msg) -> None:
        self.commands += 1

    def wait_until_up(self, ready_topics: dict, timeout: float) -> None:
        """Until every node is up and connected (RuntimeError when that takes longer than `timeout` s)."""
        from visirl_ros.node import spin_until
        from visirl_ros.processes import check_alive
        from visirl_sim.record import TOPICS

        node, rec = self.node, self.rec
        recorded = [t for t in TOPICS if t != "/clock" and (self.expert or t != "/visirl/expert_phase")]
        if not spin_until(self.ex, lambda: check_alive(self.procs) and rec.reset_client.service_is_ready()
                          and node.count_publishers("/joint_commands") > 0
                          and all(node.count_subscribers(t) >= n for t, n in ready_topics.items())
                          and rec.matched(recorded), timeout):
            raise RuntimeError(f"the evaluation graph did not come up within {timeout:g} s")

    def run_episodes(self, policy: str, seeds: list[int], sim, record: Path | None, progress: bool,
                     timeout: float) -> tuple[list[EpisodeResult], list[float]]:
        """One episode per seed, scored (and recorded into RECORD/eval_<i> when asked), with its seconds."""
        from tqdm import tqdm

        results: list[EpisodeResult] = []
        seconds: list[float] = []
        bar = tqdm(seeds, desc=f"eval {policy} (ROS graph)", unit="ep", disable=not progress, file=sys.stderr)
        try:
            for i, seed in enumerate(bar):
                t0 = time.monotonic()
                steps = self.episode(seed, None if record is None else record / f"eval_{i:03d}", timeout)
                results.append(_score(seed, steps, sim))
                seconds.append(round(time.monotonic() - t0, 3))
                bar.set_postfix(success=sum(r.success for r in results), s=seconds[-1])
        finally:
            bar.close()
            if self.rec.bag is not None:
                self.rec.close()
        return results, seconds

    def episode(self, seed: int, bag: Path | None, timeout: float) -> list:
        """Reset to `seed`, run the episode to its end; its steps' (status, privileged state) pairs."""
        from visirl_ros.node import spin_until

        from visirl_msgs.srv import ResetEpisode

        ex, rec = self.ex, self.rec
        if bag is not None:
            rec.open(bag)
        self.steps.clear()
        self.commands = 0
        rec.phase = ""
        future = rec.reset_client.call_async(ResetEpisode.Request(seed=seed))
        if not spin_until(ex, future.done, 30.0) or not future.result().success:
            raise RuntimeError(f"reset to seed {seed} failed")
        episode = future.result().episode

        def mine() -> list:
            return [(st, pv) for st, pv in self.steps if st.episode == episode]

        if not spin_until(ex, lambda: self._finished(mine()), timeout):
            raise RuntimeError(f"episode with seed {seed} did not finish within {timeout:g} s")
        # Quiet before the next reset: the policy's answer to the last step has been sent (so the simulator has
        # it too and, stopped at done, ignores it).
        spin_until(ex, lambda: self.commands >= len(mine()) or (self.expert and rec.phase == "done"), 2.0)
        if bag is not None:
            spin_until(ex, lambda: time.monotonic() - rec.last_rx > 0.15, 5.0)  # drain, then close
            rec.close()
        return mine()

    def _finished(self, got: list) -> bool:
        """Whether the episode of these steps ended (RuntimeError when a node exited)."""
        from visirl_ros.processes import check_alive

        check_alive(self.procs)
        # The expert stops commanding once done (the sim's outcome is final by then). Its phase counts from step 2
        # on: a 'done' of the last episode may still be in flight at step 0.
        return bool(got) and (got[-1][0].done or (self.expert and self.rec.phase == "done" and got[-1][0].step >= 2))


def _score(seed: int, got: list, sim) -> EpisodeResult:
    """An episode's EpisodeResult from its steps' (status, privileged state), scored as in process."""
    end = next((k for k, (st, _pv) in enumerate(got) if st.done), len(got) - 1)
    target = _positions(got[0][1])["big_cube"][:2]  # where this episode's target stands
    tracker = StageTracker(sim, target)
    for _st, pv in got[: end + 1]:
        pos = _positions(pv)
        tracker.update(pos["gripper"], pos["small_cube"])
    st, pv = got[end]
    return EpisodeResult(seed, bool(st.success), int(st.step), cube_to_target(_positions(pv)["small_cube"], sim, target),
                         st.reason, [], target_xy=[round(float(v), 4) for v in target], **tracker.fields())


def write_index(record: Path, policy: str, sim, first_seed: int, results: list[EpisodeResult],
                seconds: list[float]) -> None:
    """DIR/episodes.yaml for bags recorded through the graph, as the in-process evaluation writes it."""
    from visirl_sim.record import write_episodes_index

    from visirl_bringup.bags import eval_index

    episodes = [{"index": i, "seed": r.seed, "steps": r.steps, "success": r.success, "reason": r.reason,
                 "bag": f"eval_{i:03d}", "seconds": t} for i, (r, t) in enumerate(zip(results, seconds))]
    write_episodes_index(record, eval_index(policy, sim, first_seed, episodes))


def _non_default_fields(sim) -> dict:
    """The SimConfig fields of `sim` that differ from the defaults (cameras, views, ...), as ROS parameters."""
    from visirl_compute.configs import to_dict
    from visirl_sim.config import SimConfig

    mine, default = to_dict(sim), to_dict(SimConfig())
    return {k: v for k, v in mine.items() if v != default[k] and k not in ("image_size", "max_steps")}
