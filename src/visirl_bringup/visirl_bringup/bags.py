"""Evaluation episodes as rosbag2 bags (the topics `./visirl demos` records, privileged poses included), so
visirl_sim.dataset reads them and success can be re-checked from them (visirl_sim.success)."""

from __future__ import annotations

import time
from pathlib import Path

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
        from visirl_ros.bag import BagWriter
        from visirl_ros.convert import ns_to_stamp, rgb_to_image_msg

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
