"""Every policy by name, built from a models folder: what `./visirl eval`, the pipeline and the benches run.

  expert        the scripted expert (phase machine over IK; told the cube poses: PrivilegedPolicy)
  bc            behaviour cloning: keypoints + joints -> relative command
  replay        conditioned demo replay: demo commands regressed on the start keypoints, open loop
  fm            visual MPC under the feature-matching cost
  irl:<cost>    visual MPC under a cost learned by bi-level IRL (LEARNABLE_COSTS)
  airl          the TD-MPC agent trained on the AIRL reward (models/airl.safetensors)
  airl:<name>   another agent checkpoint in the models folder, models/<name>.safetensors (e.g. airl:privileged,
                the privileged-reward reference)

All but the expert see only the observation (visirl_planner.policy_interface); tests run each against an environment
that raises on any other access.
"""

from __future__ import annotations

from pathlib import Path

from visirl_learning.config import LEARNABLE_COSTS
from visirl_planner.policy_interface import PrivilegedPolicy


def learned_policies() -> list[str]:
    """The names of every learned policy: bc, replay, fm and irl:<cost> for each learnable cost."""
    return ["bc", "replay", "fm", *(f"irl:{c}" for c in LEARNABLE_COSTS), "airl"]


def policy_names() -> list[str]:
    return ["expert", *learned_policies()]


def check_policy_name(name: str) -> None:
    """ValueError naming the known policies unless `name` is one."""
    if name not in policy_names() and not (name.startswith("airl:") and _agent_name(name)):
        raise ValueError(f"unknown policy {name!r} (expert, bc, replay, fm, airl, airl:<checkpoint>, irl:<cost> "
                         f"with cost one of {', '.join(sorted(LEARNABLE_COSTS))})")


def _agent_name(name: str) -> str:
    """The checkpoint stem of an airl policy name: airl -> airl, airl:privileged -> airl_privileged."""
    stem = name.partition(":")[2]
    if not stem:
        return "airl"
    return f"airl_{stem}" if stem.replace("_", "").replace("-", "").isalnum() else ""


def is_agent(name: str) -> bool:
    """Whether `name` is an AIRL / TD-MPC agent policy (airl or airl:<checkpoint>)."""
    return name == "airl" or name.startswith("airl:")


def agent_checkpoint(name: str, models: Path) -> Path:
    """The checkpoint of an agent policy: airl -> models/airl.safetensors, airl:X -> models/airl_X.safetensors."""
    return models / f"{_agent_name(name)}.safetensors"


class ExpertPolicy(PrivilegedPolicy):
    """The scripted demonstrator as a policy: told the object poses at the start of each episode."""

    name = "expert"

    def __init__(self, sim):
        from visirl_sim.expert import ScriptedExpert

        self.expert = ScriptedExpert(sim)

    def reset_privileged(self, obs, scene, seed: int) -> None:
        self.expert.reset(obs.joint_position, scene.small_cube_pose, scene.big_cube_pose, episode_seed=seed)

    def act(self, obs):
        return None if self.expert.done else self.expert.act(obs.joint_position)


def make_policy(name: str, models: Path, demos: Path, mpc_cfg, sim, detector=None, prior_only: bool = False,
                planner: dict | None = None):
    """The policy `name` from the models folder; `detector`: the keypoint detector if already loaded;
    prior_only: an airl agent acts with its prior's mean, no planning (a diagnostic); planner: an airl agent's
    planner settings (TdmpcConfig fields in tdmpc.PLANNER_FIELDS) instead of those it was trained with."""
    if planner and not is_agent(name):
        raise ValueError(f"--airl-planner: airl policies only, not {name}")
    check_policy_name(name)
    if name == "expert":
        return ExpertPolicy(sim)
    if detector is None:
        from visirl_perception.train import load_detector

        detector = load_detector(models / "keypoints.safetensors")
    if name == "bc":
        from visirl_learning.baselines import load_bc
        from visirl_learning.baseline_policies import BcPolicyRunner

        return BcPolicyRunner(detector, load_bc(models / "bc.safetensors"))
    if is_agent(name):
        from visirl_learning.agent_env import agent_policy

        return agent_policy(agent_checkpoint(name, models), detector, name=name, prior_only=prior_only,
                            planner=planner)
    if name == "replay":
        from visirl_learning.baselines import load_replay
        from visirl_learning.baseline_policies import ReplayPolicy

        return ReplayPolicy(detector, load_replay(models / "replay.safetensors"))
    # fm or irl:<cost>: check_policy_name admitted nothing else
    from visirl_dynamics.data import load_sequences, make_demo_batch
    from visirl_dynamics.train import load_dynamics
    from visirl_planner.mpc_policy import MpcPolicy
    from visirl_planner.registry import load_cost

    path = models / ("fm.safetensors" if name == "fm" else f"irl_{name[4:]}.safetensors")
    cost = load_cost(path)
    dynamics = load_dynamics(models / "dynamics.safetensors")
    batch = make_demo_batch(load_sequences([demos], models / "keypoints.safetensors", progress=False),
                            log=lambda _t: None, state=dynamics.cfg.state)
    camera = None
    if dynamics.cfg.state == "points":  # 3D keypoints: the RGB-D camera's calibration, as sim_node publishes it
        if sim is None or sim.camera_views != 1:
            raise ValueError(f"{name}: a dynamics of 3D keypoints needs the one RGB-D camera's calibration")
        camera = sim.scene_camera().pinhole(sim.image_size)
    policy = MpcPolicy(name, detector, dynamics, cost, batch.z, mpc_cfg, batch.q, batch.u, camera=camera)
    if sim is not None:
        from visirl_description.cameras import WristCamera

        policy.ctrl.wrist_camera = WristCamera.from_sim(sim)  # the calibration of the wrist camera it reads
    return policy
