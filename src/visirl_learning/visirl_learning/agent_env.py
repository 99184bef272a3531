"""The agent's view of the task (no rclpy): observation features, the 5 Hz environment it trains in, the
demonstrations in the same terms, and the policy that evaluation runs.

Observation features, all from what every policy may see (detector keypoints and joint states), built by an
`Observer` (its `ObservationConfig` says which groups; D = 3K + 19 with the first four alone):
  keypoints   (`keypoints`) x, y scaled to [-1, 1] over the image,        3K
              intensity
  joints      (`joints`) panda_joint1..7 (rad)                             7
  fingers     the two fingers (x 25: 0..1)                                 2
  motion      (`joints`) joints 1..7 minus those one decision ago (x 5);   7
              without `joints`: the hand's step since one decision ago     3
              (x 25)
  hand        grasp-frame position from the joints by forward kinematics,  3
              relative to (0.5, 0, 0.2) m (x 5); without `absolute`: its
              height alone                                                 1
  cube        (`cube`) the cube's xy on the ground from one keypoint (a   12
              quadratic map, task_frame's locator, fitted on the
              demonstrations' first images against where their hands
              grasped, by forward kinematics: no simulator state): seen
              in the first image and now (2 + 2), the hand minus each of
              them (3 + 3, the cube's height the demos' grasp height), the
              hand minus where the demos released (2) (x 5); without
              `absolute`: the three differences alone                      8
  clock       (`clock`) decisions since the episode began / episode_steps  1
              (clipped to 1)
`PandaAgentEnv` steps the simulator exactly as `KeypointPolicy` does in evaluation: a decision every 6 control
steps (5 Hz) from the image of that step, the 30 Hz commands in between ramped (`CommandRamp`), the image
rendered only where a decision needs it. Its `step` also reports the simulator's success and a privileged dense
reward (`dense_reward`), the reference reward; neither is ever part of the observation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from visirl_description.actions import ActionSpace
from visirl_description.actions import CONTROL_PER_STEP, CommandRamp
from visirl_planner.policy_interface import KeypointPolicy

HAND_CENTRE = np.array([0.5, 0.0, 0.2])


@dataclass(frozen=True)
class ObservationConfig:
    """Which feature groups the agent sees beyond keypoints, joints, motion and hand (module docstring)."""

    keypoints: bool = False
    """The raw keypoints (3K). Off (the default): the image enters through the located cube alone (`cube`), and the features no longer depend on where the other keypoints fall: a workspace the
    demonstrations cover sparsely looks to the networks like the one they cover."""
    joints: bool = False
    """The arm's 7 joint angles and their change (14). Off (the default): the hand's Cartesian step (3) stands in for the change, and the arm's posture (which differs across the workspace for the same
    grasp) is not seen."""
    absolute: bool = True
    """Where things are in the workspace (the hand's xy, the cube's xy). Off: only where they are relative to
    each other (hand - cube, hand - release, the hand's height), so that a reach from a scene no demonstration
    was near looks like one from a scene a demonstration was."""
    cube: bool = True
    """The cube's ground position from the located keypoint (first image and now) and the hand relative to it
    and to the demos' release point: the Cartesian steps the action space takes, made explicit."""
    clock: bool = False
    """The episode's clock (decisions / episode_steps, clipped to 1)."""
    mirror: bool = True
    """Also learn from the demonstrations mirrored left-right (y -> -y; the actions' dy and dyaw negated): the
    task is symmetric about the vertical plane through the robot's base and the target, so each demonstration
    is also one of the mirrored scene. Needs keypoints=false and joints=false (raw keypoints and joint angles do
    not mirror by a sign). `keypoints=true joints=true mirror=false` gives the raw keypoints and joints instead
    (how the feature sets compare: docs/benchmarks.md#airl-session-20)."""
    episode_steps: int = 50
    """The clock's scale: the training episodes' length (`panda_setup` sets it to AirlConfig.episode_steps)."""

    def __post_init__(self):
        if self.episode_steps < 1:
            raise ValueError("ObservationConfig.episode_steps must be >= 1")
        if not (self.keypoints or self.cube):
            raise ValueError("ObservationConfig: cube=false needs keypoints=true (the image must enter somewhere): "
                             "cube=false keypoints=true joints=true mirror=false gives the raw features")
        if self.mirror and (self.keypoints or self.joints):
            raise ValueError("ObservationConfig: mirror=true (the default) needs keypoints=false and joints=false; "
                             "with raw keypoints or joint angles also set mirror=false")


BASIC = ObservationConfig(keypoints=True, joints=True, cube=False, clock=False, mirror=False)
"""The features of checkpoints written before ObservationConfig (keypoints, joints, motion, hand)."""


def feature_dim(num_keypoints: int, cfg: ObservationConfig = BASIC) -> int:
    return (3 * num_keypoints * cfg.keypoints + (14 if cfg.joints else 3) + 2 + (3 if cfg.absolute else 1)
            + (12 if cfg.absolute else 8) * cfg.cube + cfg.clock)


def motion_slice(num_keypoints: int, cfg: ObservationConfig = BASIC) -> slice:
    """Where the motion features sit (zero while a demonstration's last state is held)."""
    start = 3 * num_keypoints * cfg.keypoints + 7 * cfg.joints + 2
    return slice(start, start + (7 if cfg.joints else 3))


class Observer:
    """Keypoints z (K, 3) and joints q (9,) -> the agent's features (D,) float32 (module docstring). Per episode:
    `start(z0)` with the first image's keypoints, then `features(z, q, q_prev, t)` at decision t."""

    def __init__(self, num_keypoints: int, image_size: int, views: int, actions: ActionSpace,
                 cfg: ObservationConfig = BASIC, locator: dict | None = None):
        self.k, self.image_size, self.views, self.actions, self.cfg = num_keypoints, image_size, views, actions, cfg
        if cfg.cube and not locator:
            raise ValueError("Observer: the cube features need a locator (fit_locator_from_demos)")
        self.locator = locator or {}
        if cfg.cube:
            self.loc_k = int(self.locator["k"])
            self.loc_w = np.asarray(self.locator["w"], dtype=np.float64).reshape(6, 2)
            self.grasp_z = float(self.locator["grasp_z"])
            self.release = np.asarray(self.locator["release_xy"], dtype=np.float64).reshape(2)
        self.dim = feature_dim(num_keypoints, cfg)
        self.cube0 = np.zeros(2)

    def locate(self, z: np.ndarray) -> np.ndarray:
        """(2,) m: the cube's xy on the ground from keypoints (K, 3)."""
        u, v = np.asarray(z, dtype=np.float64)[self.loc_k, :2] / self.image_size
        return np.array([1.0, u, v, u * u, u * v, v * v]) @ self.loc_w

    def start(self, z0: np.ndarray) -> None:
        """A new episode from the first image's keypoints."""
        if self.cfg.cube:
            self.cube0 = self.locate(z0)

    def features(self, z: np.ndarray, q: np.ndarray, q_prev: np.ndarray, t: int = 0) -> np.ndarray:
        z = np.asarray(z, dtype=np.float64)
        if z.shape != (self.k, 3):
            raise ValueError(f"keypoints of shape {z.shape}, the agent takes ({self.k}, 3)")
        q, q_prev = np.asarray(q, dtype=np.float64), np.asarray(q_prev, dtype=np.float64)
        hand_m = self.actions.grasp_position(q)
        hand = (hand_m - HAND_CENTRE) * 5 if self.cfg.absolute else (hand_m[2:] - HAND_CENTRE[2:]) * 5
        parts = []
        if self.cfg.keypoints:
            parts.append(np.stack([z[:, 0] / (self.image_size * self.views) * 2 - 1, z[:, 1] / self.image_size * 2 - 1,
                                   z[:, 2]], axis=1).reshape(-1))
        if self.cfg.joints:
            parts += [q[:7], q[7:9] * 25, (q[:7] - q_prev[:7]) * 5, hand]
        else:
            parts += [q[7:9] * 25, (hand_m - self.actions.grasp_position(q_prev)) * 25, hand]
        if self.cfg.cube:
            now = self.locate(z)
            c0 = np.array([*self.cube0, self.grasp_z])
            cn = np.array([*now, self.grasp_z])
            if self.cfg.absolute:
                parts += [(self.cube0 - HAND_CENTRE[:2]) * 5, (now - HAND_CENTRE[:2]) * 5]
            parts += [(hand_m - c0) * 5, (hand_m - cn) * 5, (hand_m[:2] - self.release) * 5]
        if self.cfg.clock:
            parts.append([min(t / self.cfg.episode_steps, 1.0)])
        return np.concatenate(parts).astype(np.float32)

    def mirror_signs(self) -> np.ndarray:
        """(D,) +-1: the features of the scene mirrored left-right (y -> -y) are these times the features
        (ObservationConfig.mirror; its restrictions make every feature an x, y or z component or a finger)."""
        if self.cfg.keypoints or self.cfg.joints:
            raise ValueError("Observer.mirror_signs: needs keypoints=false and joints=false")
        xyz, xy = [1, -1, 1], [1, -1]
        signs = [1, 1] + xyz + (xyz if self.cfg.absolute else [1])
        if self.cfg.cube:
            signs += (xy + xy if self.cfg.absolute else []) + xyz + xyz + xy
        if self.cfg.clock:
            signs.append(1)
        out = np.asarray(signs, dtype=np.float32)
        assert out.shape == (self.dim,)
        return out

    def to_meta(self) -> dict:
        """What a checkpoint stores to rebuild this observer (with `observer_from_meta`)."""
        import dataclasses

        return {"config": dataclasses.asdict(self.cfg), "locator": self.locator}


def observer_from_meta(extra: dict, actions: ActionSpace, num_keypoints: int, image_size: int, views: int) -> Observer:
    """The Observer a checkpoint's metadata describes (BASIC where it says none: older checkpoints)."""
    from visirl_compute.configs import from_mapping

    spec = extra.get("observer") or {}
    # fields a checkpoint does not name take the value they had before they existed (not today's default)
    before = {"keypoints": True, "joints": True, "absolute": True, "mirror": False}
    cfg = from_mapping(ObservationConfig, {**before, **spec["config"]}) if "config" in spec else BASIC
    return Observer(num_keypoints, image_size, views, actions, cfg, spec.get("locator"))


def fit_locator_from_demos(seqs, actions: ActionSpace, image_size: int) -> dict:
    """The cube locator (task_frame's `fit_locator`) from one sequence per demonstrated scene: the keypoint whose
    first-image position best predicts (leave-one-out) where the hand grasped (forward kinematics at the step
    the fingers began to close), its quadratic map, the mean grasp height, and the mean release point's xy."""
    import torch

    from visirl_planner.task_frame import fit_locator, landmarks

    firsts, seen = [], set()
    for s in seqs:
        if s.seed in seen and s.seed >= 0:
            continue
        seen.add(s.seed)
        firsts.append(s)
    z0 = np.stack([s.z[0] for s in firsts])
    grasps, releases = [], []
    for s in firsts:
        tg, tr = landmarks(s.q)
        grasps.append(actions.grasp_position(s.q[tg]))
        if tg < tr < len(s.q) - 1:
            releases.append(actions.grasp_position(s.q[tr])[:2])
    grasps = np.stack(grasps)
    if len(firsts) < 3:
        raise ValueError(f"the agent's cube features (ObservationConfig.cube) need at least 3 demonstrated scenes to "
                         f"fit the cube locator, got {len(firsts)} (record more, or set cube=false)")
    k, w, loo = fit_locator(torch.as_tensor(z0), torch.as_tensor(grasps[:, :2]), image_size)
    release = np.mean(releases, axis=0) if releases else grasps[:, :2].mean(0)
    return {"k": int(k), "w": w.double().numpy().reshape(-1).tolist(), "loo_m": float(loo[k]),
            "grasp_z": float(grasps[:, 2].mean()), "release_xy": [float(x) for x in release],
            "scenes": len(firsts)}


ACTION_MIRROR = np.array([1, -1, 1, -1, 1], dtype=np.float32)
"""The action of the mirrored scene (y -> -y): dy and the turn about the vertical change sign."""


def mirrored(demos: dict[str, np.ndarray], observer: Observer) -> dict[str, np.ndarray]:
    """The demonstration episodes followed by their left-right mirror images (ObservationConfig.mirror); the
    dense reward is the same (the target lies on the plane of symmetry)."""
    signs = observer.mirror_signs()
    return {"obs": np.concatenate([demos["obs"], demos["obs"] * signs]),
            "action": np.concatenate([demos["action"], demos["action"] * ACTION_MIRROR]),
            "dense": np.concatenate([demos["dense"], demos["dense"]])}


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

    def __init__(self, sim_cfg, detector, actions: ActionSpace, observer: Observer | None = None):
        from visirl_sim.panda_env import PandaPickPlaceEnv

        self.sim_cfg = sim_cfg
        self.env = PandaPickPlaceEnv(sim_cfg)
        self.detector = detector
        self.actions = actions
        self.k = detector.cfg.num_keypoints
        self.observer = observer or Observer(self.k, sim_cfg.image_size, sim_cfg.camera_views, actions)
        self.obs_dim = self.observer.dim
        self.act_dim = actions.dim
        self.ramp = CommandRamp(CONTROL_PER_STEP)

    def _keypoints(self, rgb) -> np.ndarray:
        import torch

        from visirl_perception.keypoint_net import images_to_tensor

        with torch.no_grad():
            return self.detector(images_to_tensor(rgb))[0].numpy()

    def _features(self) -> np.ndarray:
        return self.observer.features(self.z, self.q, self.q_prev, self.t)

    def reset(self, seed: int) -> np.ndarray:
        obs = self.env.reset(seed)
        self.q = obs.joint_position.copy()
        self.q_prev = self.q.copy()
        self.z = self._keypoints(obs.rgb)
        self.observer.start(self.z)
        self.t = 0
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
        self.t += 1
        return self._features(), StepInfo(self.success, done, self.dense())

    def close(self) -> None:
        self.env.close()


def demo_episodes(seqs, actions: ActionSpace, observer: Observer, steps: int, sim) -> dict[str, np.ndarray]:
    """The demonstrations as fixed-horizon episodes: obs (E, steps + 1, D), action (E, steps, A), dense
    (E, steps). A demonstration shorter than `steps` is padded with its last state held (zero motion, the
    gripper as it last was, the clock running on): the placed, released cube at rest is what the expert's
    episodes end in."""
    obs, act, dense = [], [], []
    for s in seqs:
        n = len(s.q)
        observer.start(s.z[0])
        f = np.stack([observer.features(s.z[t], s.q[t], s.q[max(t - 1, 0)], t) for t in range(n)])
        a = actions.demo_actions(s.q, s.u)[: n - 1]
        opening = s.q[:, 7] + s.q[:, 8]
        d = np.array([dense_reward(s.gripper[t], s.small_cube[t], opening[t], sim) for t in range(1, n)])
        if n - 1 >= steps:
            f, a, d = f[: steps + 1], a[:steps], d[:steps]
        else:
            pad = steps + 1 - n
            still = np.repeat(f[-1][None], pad, axis=0)
            still[:, motion_slice(s.z.shape[1], observer.cfg)] = 0.0  # no motion while held
            if observer.cfg.clock:
                still[:, -1] = np.minimum(np.arange(n, n + pad) / observer.cfg.episode_steps, 1.0)
            f = np.concatenate([f, still])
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

    def __init__(self, detector, agent, actions: ActionSpace, observer: Observer, name: str = "airl",
                 prior_only: bool = False):
        super().__init__(detector)
        self.agent, self.actions, self.observer = agent, actions, observer
        self.name = name
        self.prior_only = prior_only

    def reset(self, obs) -> None:
        super().reset(obs)
        self.agent.reset()
        self._acted_before = dict(self.agent.acted)
        self._prior_only_decisions = 0

    def decide(self, z, q, q_prev) -> np.ndarray:
        if self.step == 0:  # the first decision sees the reset's image: the episode's first keypoints
            self.observer.start(z)
        f = self.observer.features(z, q, q_prev, self.step // CONTROL_PER_STEP)
        if self.prior_only:
            self._prior_only_decisions += 1
            a = self.agent.prior_action(f, sample=False)
        else:
            a = self.agent.plan(f, explore=False)
        return self.actions.command(a, q)

    def episode_stats(self) -> dict:
        """Which acted in this episode, decision by decision: {"acted": {"plan": n, "prior": m}} (the planner's
        gate, TdmpcConfig.plan_gate; with prior_only every decision is the prior's)."""
        before = getattr(self, "_acted_before", {"plan": 0, "prior": 0})
        acted = {k: self.agent.acted[k] - before.get(k, 0) for k in ("plan", "prior")}
        acted["prior"] += getattr(self, "_prior_only_decisions", 0)
        return {"acted": acted}


def panda_setup(demo_folders, keypoints_ckpt, action_cfg=None, episode_steps: int = 50, sim_overrides=None,
                progress: bool = True, all_phases: bool = True, obs_cfg: ObservationConfig | None = None):
    """What train_airl needs for the pick-and-place task: (make_env, demo episodes, action space, meta).
    The simulator is configured like the detector's images (image_size, camera_views) plus `sim_overrides`;
    the observer (`obs_cfg`, default ObservationConfig() with episode_steps) fits its locator on the demos."""
    import dataclasses

    from visirl_dynamics.data import load_sequences
    from visirl_perception.train import load_detector
    from visirl_sim.config import SimConfig
    from visirl_compute.configs import from_mapping

    detector = load_detector(keypoints_ckpt)
    size, views = detector.cfg.image_size, detector.cfg.views
    sim = from_mapping(SimConfig, {**dict(sim_overrides or {}), "image_size": size, "camera_views": views})
    actions = ActionSpace(action_cfg)
    seqs = load_sequences(list(demo_folders), keypoints_ckpt, progress=progress, all_phases=all_phases)
    if not seqs:
        raise ValueError(f"no demonstrations in {', '.join(map(str, demo_folders))}")
    obs_cfg = dataclasses.replace(obs_cfg or ObservationConfig(), episode_steps=episode_steps)
    locator = fit_locator_from_demos(seqs, actions, size) if obs_cfg.cube else None
    observer = Observer(detector.cfg.num_keypoints, size, views, actions, obs_cfg, locator)
    demos = demo_episodes(seqs, actions, observer, episode_steps, sim)
    if obs_cfg.mirror:
        demos = mirrored(demos, observer)
    meta = {"observer": observer.to_meta(), "keypoints": str(keypoints_ckpt), "num_keypoints": detector.cfg.num_keypoints, "image_size": size,
            "views": views, "demos": [str(d) for d in demo_folders], "demo_episodes": len(seqs),
            "sim": {f.name: getattr(sim, f.name) for f in dataclasses.fields(sim)
                    if getattr(sim, f.name) != getattr(SimConfig(), f.name)}}
    return (lambda: PandaAgentEnv(sim, detector, actions,
                                  Observer(detector.cfg.num_keypoints, size, views, actions, obs_cfg, locator))), \
        demos, actions, meta


def agent_policy(checkpoint, detector, name: str = "airl", prior_only: bool = False,
                 planner: dict | None = None) -> AirlPolicy:
    """The AirlPolicy of an agent checkpoint (./visirl train airl), checked against the detector: ValueError
    (one line, naming the file) when they disagree on the keypoint count or the image. prior_only: act with
    the prior's mean, no planning (a diagnostic); planner: TdmpcConfig planner fields (tdmpc.PLANNER_FIELDS)
    to plan with instead of the trained agent's."""
    from visirl_description.actions import ActionSpace
    from visirl_learning.airl import load_airl
    from visirl_learning.tdmpc import with_planner

    agent, _disc, action_cfg, meta = load_airl(checkpoint)
    if planner:
        agent.cfg = with_planner(agent.cfg, planner)
    extra = meta.get("extra", {})
    k, size, views = detector.cfg.num_keypoints, detector.cfg.image_size, detector.cfg.views
    actions = ActionSpace(action_cfg)
    try:
        observer = observer_from_meta(extra, actions, k, size, views)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{checkpoint}: its observer cannot be rebuilt ({exc})") from None
    if meta["config"]["obs_dim"] != observer.dim:
        raise ValueError(f"{checkpoint}: an agent of {meta['config']['obs_dim']} observation features, the "
                         f"detector's K={k} keypoints give {observer.dim}")
    if (extra.get("image_size", size), extra.get("views", views)) != (size, views):
        raise ValueError(f"{checkpoint}: trained on {extra.get('image_size')} px x {extra.get('views')} views, the "
                         f"detector sees {size} px x {views}")
    return AirlPolicy(detector, agent, actions, observer, name=name, prior_only=prior_only)
