"""The agent's view of the task (no rclpy): observation features, the 5 Hz environment it trains in, the
demonstrations in the same terms, and the policy that evaluation runs.

Observation features (D = 3K + 19), all from what every policy may see (detector keypoints and joint states):
  keypoints   x, y scaled to [-1, 1] over the image, intensity            3K
  joints      panda_joint1..7 (rad), the two fingers (x 25: 0..1)          9
  motion      joints 1..7 minus those one decision ago (x 5)               7
  hand        grasp-frame position from the joints by forward kinematics,  3
              relative to (0.5, 0, 0.2) m (x 5)
`PandaAgentEnv` steps the simulator exactly as `KeypointPolicy` does in evaluation: a decision every 6 control
steps (5 Hz) from the image of that step, the 30 Hz commands in between ramped (`CommandRamp`), the image
rendered only where a decision needs it. Its `step` also reports the simulator's success and a privileged dense
reward (`dense_reward`), the reference reward; neither is ever part of the observation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from visirl_learning.actions import ActionSpace
from visirl_planner.policy import CONTROL_PER_STEP, CommandRamp, KeypointPolicy

HAND_CENTRE = np.array([0.5, 0.0, 0.2])


def feature_dim(num_keypoints: int) -> int:
    return 3 * num_keypoints + 19


def features(z: np.ndarray, q: np.ndarray, q_prev: np.ndarray, image_size: int, views: int,
             actions: ActionSpace) -> np.ndarray:
    """(D,) float32 observation features of keypoints z (K, 3), joints q (9,) and those one decision ago."""
    z = np.asarray(z, dtype=np.float64)
    kp = np.stack([z[:, 0] / (image_size * views) * 2 - 1, z[:, 1] / image_size * 2 - 1, z[:, 2]], axis=1)
    q, q_prev = np.asarray(q, dtype=np.float64), np.asarray(q_prev, dtype=np.float64)
    hand = (actions.grasp_position(q) - HAND_CENTRE) * 5
    return np.concatenate([kp.reshape(-1), q[:7], q[7:9] * 25, (q[:7] - q_prev[:7]) * 5, hand]).astype(np.float32)


def dense_reward(gripper: np.ndarray, cube: np.ndarray, finger_opening: float, sim) -> float:
    """The privileged reference reward of one state (simulator poses, never an input): reach the cube, lift it,
    carry it over the target, leave it there released. gripper, cube: (3,) m; sim: the SimConfig."""
    from visirl_sim.success import on_target

    gripper, cube = np.asarray(gripper, dtype=np.float64), np.asarray(cube, dtype=np.float64)
    reach = 1 - np.tanh(10 * np.linalg.norm(gripper - cube))
    lifted = float(cube[2] > sim.small_cube_size / 2 + 0.02)
    top = np.array([*sim.big_cube_xy, sim.big_cube_size + sim.small_cube_size / 2])
    carry = 1 - np.tanh(5 * np.linalg.norm(cube - top))
    on = float(on_target(cube, sim.big_cube_xy, sim))
    released = float(finger_opening > sim.small_cube_size + 0.01 or np.linalg.norm(gripper - cube) > 0.06)
    return float(reach + lifted * (1 + 2 * carry) + on * (2 + 3 * released))


@dataclass
class StepInfo:
    success: bool
    """The simulator's success (1 s at rest on the target) reached at some point of the episode."""
    done: bool
    """The simulator ended the episode (success held, or its step limit)."""
    dense: float
    """Privileged dense reward of the new state (reference runs and diagnostics only)."""


class PandaAgentEnv:
    """The pick-and-place task at 5 Hz in process, in the agent's features and actions (module docstring)."""

    def __init__(self, sim_cfg, detector, actions: ActionSpace):
        from visirl_sim.panda_env import PandaPickPlaceEnv

        self.sim_cfg = sim_cfg
        self.env = PandaPickPlaceEnv(sim_cfg)
        self.detector = detector
        self.actions = actions
        self.k = detector.cfg.num_keypoints
        self.obs_dim = feature_dim(self.k)
        self.act_dim = actions.dim
        self.ramp = CommandRamp(CONTROL_PER_STEP)

    def _keypoints(self, rgb) -> np.ndarray:
        import torch

        from visirl_perception.keypoint_net import images_to_tensor

        with torch.no_grad():
            return self.detector(images_to_tensor(rgb))[0].numpy()

    def _features(self) -> np.ndarray:
        return features(self.z, self.q, self.q_prev, self.sim_cfg.image_size, self.sim_cfg.camera_views,
                        self.actions)

    def reset(self, seed: int) -> np.ndarray:
        obs = self.env.reset(seed)
        self.q = obs.joint_position.copy()
        self.q_prev = self.q.copy()
        self.z = self._keypoints(obs.rgb)
        self.ramp.reset(obs.last_command)
        self.success = False
        return self._features()

    def dense(self) -> float:
        p = self.env.privileged()
        return dense_reward(p.gripper_pose[:3], p.small_cube_pose[:3], p.finger_opening, self.sim_cfg)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, StepInfo]:
        self.ramp.decide(self.actions.command(action, self.q))
        done = False
        for k in range(CONTROL_PER_STEP):
            obs, out = self.env.step(self.ramp.command(k), render=k == CONTROL_PER_STEP - 1)
            self.success |= out.success
            done |= out.done
        self.q_prev, self.q = self.q, obs.joint_position.copy()
        self.z = self._keypoints(obs.rgb)
        return self._features(), StepInfo(self.success, done, self.dense())

    def close(self) -> None:
        self.env.close()


def demo_episodes(seqs, actions: ActionSpace, image_size: int, views: int, steps: int, sim) -> dict[str, np.ndarray]:
    """The demonstrations as fixed-horizon episodes: obs (E, steps + 1, D), action (E, steps, A), dense
    (E, steps). A demonstration shorter than `steps` is padded with its last state held (zero motion, the
    gripper as it last was): the placed, released cube at rest is what the expert's episodes end in."""
    obs, act, dense = [], [], []
    for s in seqs:
        n = len(s.q)
        f = np.stack([features(s.z[t], s.q[t], s.q[max(t - 1, 0)], image_size, views, actions) for t in range(n)])
        a = actions.demo_actions(s.q, s.u)[: n - 1]
        opening = s.q[:, 7] + s.q[:, 8]
        d = np.array([dense_reward(s.gripper[t], s.small_cube[t], opening[t], sim) for t in range(1, n)])
        if n - 1 >= steps:
            f, a, d = f[: steps + 1], a[:steps], d[:steps]
        else:
            pad = steps + 1 - n
            still = f[-1].copy()
            still[3 * s.z.shape[1] + 9: 3 * s.z.shape[1] + 16] = 0.0  # no motion while held
            f = np.concatenate([f, np.repeat(still[None], pad, axis=0)])
            hold = np.zeros((pad, actions.dim))
            hold[:, 4] = a[-1, 4] if len(a) else 1.0
            a = np.concatenate([a, hold])
            d = np.concatenate([d, np.full(pad, d[-1] if len(d) else 0.0)])
        obs.append(f)
        act.append(a)
        dense.append(d)
    return {"obs": np.stack(obs).astype(np.float32), "action": np.stack(act).astype(np.float32),
            "dense": np.stack(dense).astype(np.float32)}


class AirlPolicy(KeypointPolicy):
    """The trained TD-MPC agent as a policy: keypoints + joints -> features -> MPPI action -> joint command."""

    name = "airl"

    def __init__(self, detector, agent, actions: ActionSpace, image_size: int, views: int, name: str = "airl",
                 prior_only: bool = False):
        super().__init__(detector)
        self.agent, self.actions = agent, actions
        self.image_size, self.views = image_size, views
        self.name = name
        self.prior_only = prior_only

    def reset(self, obs) -> None:
        super().reset(obs)
        self.agent.reset()

    def decide(self, z, q, q_prev) -> np.ndarray:
        f = features(z, q, q_prev, self.image_size, self.views, self.actions)
        a = self.agent.prior_action(f, sample=False) if self.prior_only else self.agent.plan(f, explore=False)
        return self.actions.command(a, q)


def panda_setup(demo_folders, keypoints_ckpt, action_cfg=None, episode_steps: int = 50, sim_overrides=None,
                progress: bool = True, all_phases: bool = True):
    """What train_airl needs for the pick-and-place task: (make_env, demo episodes, action space, meta).
    The simulator is configured like the detector's images (image_size, camera_views) plus `sim_overrides`."""
    import dataclasses

    from visirl_dynamics.data import load_sequences
    from visirl_perception.train import load_detector
    from visirl_sim.config import SimConfig
    from visirl_tools.configs import from_mapping

    detector = load_detector(keypoints_ckpt)
    size, views = detector.cfg.image_size, detector.cfg.views
    sim = from_mapping(SimConfig, {**dict(sim_overrides or {}), "image_size": size, "camera_views": views})
    actions = ActionSpace(action_cfg)
    seqs = load_sequences(list(demo_folders), keypoints_ckpt, progress=progress, all_phases=all_phases)
    if not seqs:
        raise ValueError(f"no demonstrations in {', '.join(map(str, demo_folders))}")
    demos = demo_episodes(seqs, actions, size, views, episode_steps, sim)
    meta = {"keypoints": str(keypoints_ckpt), "num_keypoints": detector.cfg.num_keypoints, "image_size": size,
            "views": views, "demos": [str(d) for d in demo_folders], "demo_episodes": len(seqs),
            "sim": {f.name: getattr(sim, f.name) for f in dataclasses.fields(sim)
                    if getattr(sim, f.name) != getattr(SimConfig(), f.name)}}
    return (lambda: PandaAgentEnv(sim, detector, actions)), demos, actions, meta


def agent_policy(checkpoint, detector, name: str = "airl", prior_only: bool = False) -> AirlPolicy:
    """The AirlPolicy of an agent checkpoint (./visirl train airl), checked against the detector: ValueError
    (one line, naming the file) when they disagree on the keypoint count or the image. prior_only: act with
    the prior's mean, no planning (a diagnostic)."""
    from visirl_learning.actions import ActionSpace
    from visirl_learning.airl import load_airl

    agent, _disc, action_cfg, meta = load_airl(checkpoint)
    extra = meta.get("extra", {})
    k, size, views = detector.cfg.num_keypoints, detector.cfg.image_size, detector.cfg.views
    if meta["config"]["obs_dim"] != feature_dim(k):
        raise ValueError(f"{checkpoint}: an agent of {meta['config']['obs_dim']} observation features, the "
                         f"detector's K={k} keypoints give {feature_dim(k)}")
    if (extra.get("image_size", size), extra.get("views", views)) != (size, views):
        raise ValueError(f"{checkpoint}: trained on {extra.get('image_size')} px x {extra.get('views')} views, the "
                         f"detector sees {size} px x {views}")
    return AirlPolicy(detector, agent, ActionSpace(action_cfg), size, views, name=name, prior_only=prior_only)
