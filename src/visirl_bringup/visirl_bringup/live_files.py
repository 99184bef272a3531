"""What the live graph needs beyond a pipeline run's models: RUN/live/goal.npz (the goal from the
demonstrations) and RUN/live/params.yaml (a ROS 2 parameters file for sim_node, keypoint_node and mpc_node: the
policy's MPC settings, the checkpoints, the wrist camera's calibration). Written by the pipeline's `live` stage and
by `./visirl launch` when missing."""

from __future__ import annotations

import os
from dataclasses import asdict
from pathlib import Path

from visirl_bringup.chains import chain_root


LIVE_META = "live.yaml"
"""RUN/live/live.yaml: which policy the live files were written for, and whether it decides from 3D keypoints
(then the graph runs the RGB-D camera: `./visirl launch` sets depth:=true)."""


def read_live_meta(run: Path) -> dict:
    """RUN/live/live.yaml as a dict ({} when missing: live files of an older run, written for irl:task_frame)."""
    import yaml

    path = Path(run) / "live" / LIVE_META
    return (yaml.safe_load(path.read_text()) or {}) if path.is_file() else {}


def write_live_files(run: Path, policy: str, mpc_cfg, log=print) -> Path:
    """Write RUN/live/goal.npz, RUN/live/params.yaml and RUN/live/live.yaml for the live graph from the policy's
    models and demonstrations (`chain_root`); returns the live folder. mpc_cfg: the policy's MpcConfig."""
    import yaml

    from visirl_bringup.evaluate import sim_for
    from visirl_bringup.policy_registry import make_policy
    from visirl_perception.train import load_detector, sim_config_for
    from visirl_planner.goals import save_goal

    run = Path(run)
    root = chain_root(run, policy)
    models, demos = root / "models", root / "data" / "demos"
    for need in (models / "keypoints.safetensors", models / "dynamics.safetensors", demos):
        if not need.exists():
            raise FileNotFoundError(f"{need}: not found (run ./visirl pipeline first, or give the run folder)")
    detector = load_detector(models / "keypoints.safetensors")
    sim = sim_config_for(detector)
    if mpc_cfg.uses_wrist:
        sim = sim.replace(wrist_camera=True)
    pol = make_policy(policy, models, demos, mpc_cfg, sim, detector)
    depth = sim_for(pol, sim).render_depth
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
    _write_atomic(live / "params.yaml", header + yaml.safe_dump(params, sort_keys=False))
    _write_atomic(live / LIVE_META, "# What RUN/live/ was written for (./visirl launch reads it).\n"
                  + yaml.safe_dump({"policy": policy, "depth": bool(depth), "models": str(models.resolve())},
                                   sort_keys=False))
    log(f"live: wrote {live / 'goal.npz'} and {live / 'params.yaml'} ({policy}"
        + (", RGB-D camera: 3D keypoints" if depth else "") + ")")
    return live


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
