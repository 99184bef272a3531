"""What the live graph needs beyond a pipeline run's models: RUN/live/goal.npz (the goal from the
demonstrations) and RUN/live/params.yaml (a ROS 2 parameters file for sim_node, keypoint_node and mpc_node: the
policy's MPC settings, the checkpoints, the wrist camera's calibration). Written by the pipeline's `live` stage and
by `./visirl launch` when missing."""

from __future__ import annotations

import os
from dataclasses import asdict
from pathlib import Path


def write_live_files(run: Path, policy: str, mpc_cfg, log=print) -> Path:
    """Write RUN/live/goal.npz and RUN/live/params.yaml for the live graph from RUN/models and RUN/data/demos;
    returns the live folder. mpc_cfg: the policy's MpcConfig."""
    import yaml

    from visirl_bringup.policy_registry import make_policy
    from visirl_perception.train import load_detector, sim_config_for
    from visirl_planner.goals import save_goal

    run = Path(run)
    models, demos = run / "models", run / "data" / "demos"
    for need in (models / "keypoints.safetensors", models / "dynamics.safetensors", demos):
        if not need.exists():
            raise FileNotFoundError(f"{need}: not found (run ./visirl pipeline first, or give the run folder)")
    detector = load_detector(models / "keypoints.safetensors")
    sim = sim_config_for(detector)
    if mpc_cfg.uses_wrist:
        sim = sim.replace(wrist_camera=True)
    pol = make_policy(policy, models, demos, mpc_cfg, sim, detector)
    live = run / "live"
    live.mkdir(parents=True, exist_ok=True)
    goal = save_goal(live / "goal.npz", pol.demos_z.numpy(), sim.image_size, source=str(demos),
                     joints=None if pol.demos_q is None else pol.demos_q.numpy(),
                     commands=None if pol.demos_u is None else pol.demos_u.numpy())
    cost = models / ("fm.safetensors" if policy == "fm" else f"irl_{policy[4:]}.safetensors")
    mpc = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(mpc_cfg).items()
           if not isinstance(v, (list, tuple)) or v}
    mpc.update(dynamics=str(models.resolve() / "dynamics.safetensors"), cost_checkpoint=str(cost.resolve()),
               goal=str(Path(goal).resolve()), goal_mode="relative", step_mode="timer", rate_hz=5.0,
               control_per_step=sim.control_hz // 5, threads=1,
               wrist_fov_deg=float(sim.wrist_fov_deg), wrist_offset=[float(v) for v in sim.wrist_offset])
    params = {
        "sim_node": {"ros__parameters": {"camera_from": str((models / "keypoints.safetensors").resolve()),
                                         "wrist_camera": bool(mpc_cfg.uses_wrist)}},
        "keypoint_node": {"ros__parameters": {"checkpoint": str((models / "keypoints.safetensors").resolve()),
                                              "threads": 1}},
        "mpc_node": {"ros__parameters": mpc},
    }
    header = (f"# The live graph's parameters for {policy}, written by `./visirl launch` / the pipeline from "
              f"{models}.\n# Used by src/visirl_bringup/launch/live.launch.yaml; regenerate with "
              f"`./visirl launch --prepare`.\n")
    tmp = live / "params.yaml.tmp"
    tmp.write_text(header + yaml.safe_dump(params, sort_keys=False))
    os.replace(tmp, live / "params.yaml")
    log(f"live: wrote {live / 'goal.npz'} and {live / 'params.yaml'} ({policy})")
    return live
