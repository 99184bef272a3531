"""Gradient-based bi-level IRL (the paper's Algorithm 1), no rclpy: `./visirl train irl --cost NAME`.

Inner loop: from u_init = 0, N gradient steps of size alpha on each demo's action sequence u_1..T under the
cost C_psi, through the learned dynamics (GradientMPC.optimize with create_graph=True). Outer loop: the
predicted keypoints z_hat(psi) are compared with the demonstration's, L_IRL = sum_t ||z_demo,t - z_hat_t||^2
(x, y in image-side units, summed over keypoints, averaged over demos), and Adam updates psi with the
gradient through the inner steps (the chain rule of the paper's eq. for dL/dpsi). Demos are relative: each
is planned from its own start and scored against itself, and costs only see keypoints relative to a goal or
to each other. Demos of different lengths are padded with their last step (the arm holds still).
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from visirl_learning.config import IrlConfig  # noqa: F401  (re-exported)
from visirl_planner.config import MpcConfig
from visirl_dynamics.data import DemoBatch
from visirl_planner.registry import CHECKPOINT_KIND, make_cost
from visirl_planner.mpc import GradientMPC, PlanState, joint_rollout
from visirl_compute.checkpoint import CheckpointError, load_checkpoint, restore, save_checkpoint
from visirl_compute.files import write_json_atomic



def build_cost(cfg: IrlConfig, num_keypoints: int, horizon: int, image_size: int = 64):
    kw = {}
    if cfg.cost in ("time_dependent", "keypoint_frame_time_dependent", "points_frame_time_dependent"):
        kw["horizon"] = horizon
    if cfg.cost in ("rbf", "relational", "task_frame", "keypoint_frame", "points_frame"):
        kw["centres"] = cfg.rbf_centres
    if cfg.cost == "task_frame":
        kw["image_size"] = int(image_size)
    if cfg.cost.startswith("keypoint_frame"):
        kw["posture_weight"] = float(cfg.posture_weight)
    if cfg.cost.startswith("points_frame"):
        kw["opening_lead"] = int(cfg.opening_lead)
    return make_cost(cfg.cost, num_keypoints=num_keypoints, **kw), kw


class BilevelIrl:
    """The inner planner and the outer loss for one dynamics model and one cost."""

    def __init__(self, dynamics, cost, cfg: IrlConfig, horizon: int):
        self.dynamics, self.cost, self.cfg = dynamics, cost, cfg
        self.mpc = self.planner(horizon)

    def planner(self, horizon: int) -> GradientMPC:
        cfg = self.cfg
        return GradientMPC(joint_rollout(self.dynamics, self.cost), MpcConfig(optimizer=cfg.inner_optimizer, lr=cfg.inner_lr,
                                                    lr_decay=cfg.inner_lr_decay,
                                                    iterations=cfg.inner_steps, horizon=horizon,
                                                    max_joint_step=cfg.max_joint_step,
                                                    max_finger_step=cfg.max_finger_step))

    def predict(self, demos: DemoBatch, create_graph: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
        """(z_hat (D, T, K, 3), q_hat (D, T, 9)): the rollout of the actions the inner loop finds for each
        demo's start."""
        z0, q0 = demos.z[:, 0], demos.q[:, 0]
        state = PlanState(z0, q0, q0)
        goal = self.cost.demo_goal(demos.z, demos.q, demos.u)  # relative demos: each planned from and scored against itself
        horizon = demos.z.shape[1] - 1
        if horizon != self.mpc.cfg.horizon:  # e.g. held-out demos of another length
            self.mpc = self.planner(horizon)
        du = self.mpc.optimize(state, self.cost, goal, create_graph=create_graph)
        return self.mpc.dynamics.rollout(z0, q0, q0, du)

    def _error(self, z_hat, q_hat, z, q) -> torch.Tensor:
        """(D,) sum over steps of the keypoint errors (x, y / image size; 3D points: x, y, z in units of the
        points_frame cost's POINT_SCALE) and, with joint_loss_weight, arm-joint errors."""
        if getattr(self.dynamics.cfg, "state", "image") == "points":
            from visirl_planner.points_frame import POINT_SCALE

            loss = ((z_hat - z) / POINT_SCALE).pow(2).sum((1, 2, 3))
        else:
            n = self.dynamics.cfg.image_size
            loss = ((z_hat[..., :2] - z[..., :2]) / n).pow(2).sum((1, 2, 3))
        if self.cfg.joint_loss_weight > 0:
            loss = loss + self.cfg.joint_loss_weight * (q_hat[..., :7] - q[..., :7]).pow(2).sum((1, 2))
        return loss

    def window_starts(self, demos: DemoBatch, step: int | None) -> list[int]:
        """The demo steps this outer iteration plans windows from (IrlConfig.window_starts of them, drawn from
        (seed, step); all with step None or window_starts 0)."""
        starts = list(range(demos.z.shape[1] - 1))
        n = self.cfg.window_starts
        if step is None or not n or n >= len(starts):
            return starts
        return sorted(np.random.default_rng([self.cfg.seed, 1, step]).choice(starts, n, replace=False).tolist())

    def window_loss(self, demos: DemoBatch, create_graph: bool = True, step: int | None = None) -> torch.Tensor:
        """The controller's problem (IrlConfig.inner_horizon H > 0): from demo step t (each of `window_starts`),
        an H-step plan from the demo's state (z_t, q_t, q_t-1) against the cost's demo goal seen from step t
        (`Goal.from_step(t)`, as MpcController.goal_now hands it to the planner at goal step t);
        the loss sums each window's predicted steps' errors against the demo's t+1..t+H, averaged over demos
        and over the windows' starts (so that its scale does not depend on how many are drawn)."""
        goal = self.cost.demo_goal(demos.z, demos.q, demos.u)
        total, starts = 0.0, self.window_starts(demos, step)
        last = demos.z.shape[1] - 1
        for t in starts:
            h = min(self.cfg.inner_horizon, last - t)
            if h != self.mpc.cfg.horizon:
                self.mpc = self.planner(h)
            q_prev = demos.q[:, max(t - 1, 0)]
            state = PlanState(demos.z[:, t], demos.q[:, t], q_prev)
            du = self.mpc.optimize(state, self.cost, self.goal_at(goal, t), create_graph=create_graph)
            z_hat, q_hat = self.mpc.dynamics.rollout(state.z, state.q, state.q_prev, du)
            total = total + self._error(z_hat[:, 1:], q_hat[:, 1:], demos.z[:, t + 1: t + 1 + h],
                                        demos.q[:, t + 1: t + 1 + h]).mean()
        return total / len(starts)

    def goal_at(self, goal, t: int):
        """The demo goal as the controller hands it to the planner at demo step t: for a cost that follows the
        scene's progress (points_frame) the steps after t (`goal_from_progress`), else `Goal.from_step(t)` (the
        clock's goal step t)."""
        if hasattr(self.cost, "goal_from_progress"):
            return self.cost.goal_from_progress(goal, t)
        return goal.from_step(t)

    def loss(self, demos: DemoBatch, create_graph: bool = True, step: int | None = None) -> torch.Tensor:
        """L_IRL = sum_t ||z_demo,t - z_hat_t||^2 (x, y / image size), averaged over demos; plus
        `joint_loss_weight` * sum_t ||q_demo,t - q_hat_t||^2 (arm joints, rad) where that is on. With
        IrlConfig.inner_horizon > 0 the same errors over receding windows (`window_loss`; `step` draws their
        starts, None: every start)."""
        if self.cfg.inner_horizon > 0:
            return self.window_loss(demos, create_graph, step)
        z_hat, q_hat = self.predict(demos, create_graph)
        return self._error(z_hat, q_hat, demos.z, demos.q).mean()


def train_irl(dynamics, demos: DemoBatch, out: str | Path, cfg: IrlConfig, held_out: DemoBatch | None = None,
              resume: bool = True, progress: bool = True, stop_after: int | None = None,
              on_progress=None, data_info: dict | None = None, should_stop=None, progress_every: int = 10,
              max_seconds: float | None = None, calibration: DemoBatch | None = None) -> dict:
    """Train (or resume) psi; writes the checkpoint, <stem>.json and <stem>_loss.png; returns the record.

    on_progress(step, total, loss, metrics) is called every `progress_every` steps (the trainer node publishes
    it); should_stop() is polled every step: when it returns True the run checkpoints and returns early (a
    later call resumes from there).
    """
    from tqdm import tqdm

    from visirl_compute.threads import process_budget

    out = Path(out)
    process_budget(cfg.threads)  # the thread policy (visirl_compute.threads)
    k, horizon = demos.z.shape[2], demos.z.shape[1] - 1
    if k != dynamics.cfg.num_keypoints:
        raise ValueError(f"demonstrations have K={k} keypoints, the dynamics model expects K={dynamics.cfg.num_keypoints}")
    cost, cost_kw = build_cost(cfg, k, horizon, dynamics.cfg.image_size)
    cost.prepare(demos.z, demos.q, dynamics.cfg.image_size, calibration)
    optim = torch.optim.Adam(cost.parameters(), lr=cfg.outer_lr)
    irl = BilevelIrl(dynamics, cost, cfg, horizon)
    config = {"irl": asdict(cfg), "cost": cfg.cost, "cost_kwargs": cost_kw, "num_keypoints": k,
              "image_size": dynamics.cfg.image_size, "horizon": horizon}
    record = {"config": config, "curve": [], "val_curve": [], "demos": demos.names, "data": data_info or {}}
    if hasattr(cost, "locator_loo"):  # task_frame: how well its cube locator was calibrated
        record["locator"] = {"episodes": int(getattr(cost, "calibration_episodes", len(demos.names))),
                             "keypoint": int(cost.locator_k),
                             "loo_error_cm": round(100 * float(cost.locator_loo[int(cost.locator_k)]), 2),
                             "target_fitted": bool(cost.sees_target),
                             "target_keypoint": int(cost.target_k) if cost.sees_target else None,
                             "target_loo_error_cm": (round(100 * float(cost.target_loo[int(cost.target_k)]), 2)
                                                     if cost.sees_target else None)}
    step = 0
    if resume and out.exists():
        tensors, meta = load_checkpoint(out, CHECKPOINT_KIND)
        free = ("iterations", "checkpoint_every", "threads")  # may change between runs (e.g. train longer)

        def fixed(c):
            return {**c, "irl": {k: v for k, v in c["irl"].items() if k not in free}}

        if fixed(meta["config"]) != fixed(config):
            raise CheckpointError(f"{out}: was trained with another configuration; use a new --out")
        step = restore(tensors, meta, cost, optim)
        record = meta["extra"]["record"]
        record["config"] = config
        print(f"resuming {out} at step {step}/{cfg.iterations}", file=sys.stderr)
    if "initial_loss" not in record:  # once per run, not again on every resume
        record["initial_loss"] = float(irl.loss(demos, create_graph=False))
    bar = tqdm(total=cfg.iterations, initial=step, desc=f"train irl ({cfg.cost})", unit="it", disable=not progress,
               file=sys.stderr)
    t0 = time.monotonic()
    end = cfg.iterations if stop_after is None else min(cfg.iterations, stop_after)
    skipped = record.get("skipped", 0)
    while step < end:
        batch = demos
        if cfg.batch_size and cfg.batch_size < len(demos.names):
            idx = np.random.default_rng([cfg.seed, step]).choice(len(demos.names), cfg.batch_size, replace=False)
            batch = demos.subset(idx)
        loss = irl.loss(batch, step=step)
        optim.zero_grad(set_to_none=True)
        if not torch.isfinite(loss):
            skipped += 1  # a NaN/inf loss: logged and skipped, psi unchanged
            if skipped in (1, 10, 100):
                print(f"warning: non-finite IRL loss at step {step} ({skipped} skipped so far)", file=sys.stderr)
        else:
            loss.backward()
            grads_ok = all(p.grad is None or torch.isfinite(p.grad).all() for p in cost.parameters())
            if grads_ok:
                optim.step()
            else:
                skipped += 1
        step += 1
        value = float(loss.detach())
        if step % 10 == 0 or step == cfg.iterations:
            record["curve"].append([step, value])
        bar.update(1)
        if step % 25 == 0:
            bar.set_postfix(loss=f"{value:.4f}")
        stop = (should_stop is not None and should_stop()) or \
            (max_seconds is not None and record.get("seconds", 0.0) + time.monotonic() - t0 >= max_seconds)
        if on_progress is not None and step % progress_every == 0:
            on_progress(step, cfg.iterations, value, {"skipped": float(skipped)})
        if step % cfg.checkpoint_every == 0 or step == end or stop:
            record["skipped"] = skipped
            if held_out is not None:
                record["val_curve"].append([step, float(irl.loss(held_out, create_graph=False))])
            record["seconds"] = record.get("seconds", 0.0) + time.monotonic() - t0
            t0 = time.monotonic()
            save_checkpoint(out, CHECKPOINT_KIND, cost, config, step, optim, extra={"record": record})
            if on_progress is not None and record["val_curve"]:
                on_progress(step, cfg.iterations, value, {"held_out_loss": record["val_curve"][-1][1],
                                                          "skipped": float(skipped)})
        if stop:
            break
    bar.close()
    if step == 0 and end == 0:  # the untrained cost (iterations or stop_after 0): psi as initialised, prepared
        if held_out is not None:
            record["val_curve"].append([0, float(irl.loss(held_out, create_graph=False))])
        record["curve"].append([0, record["initial_loss"]])
        save_checkpoint(out, CHECKPOINT_KIND, cost, config, 0, optim, extra={"record": record})
    if step < cfg.iterations:
        return record
    record["final_loss"] = record["curve"][-1][1] if record["curve"] else float("nan")
    write_json_atomic(out.with_suffix(".json"), record)
    plot_curves([out], out.with_name(out.stem + "_loss.png"))
    return record


def plot_curves(checkpoints: list[Path], png: Path) -> Path:
    """IRL loss vs outer iteration for each checkpoint's record (the paper's Fig. 2(l) when given all costs)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4), dpi=120)
    for ckpt in checkpoints:
        rec = json.loads(Path(ckpt).with_suffix(".json").read_text()) if Path(ckpt).with_suffix(".json").exists() \
            else load_checkpoint(ckpt, CHECKPOINT_KIND)[1]["extra"]["record"]
        curve = np.asarray(rec["curve"])
        name = rec["config"]["cost"]
        if len(curve):
            label = "feature matching (train, per projection iteration)" if name == "fm" else f"{name} (train)"
            ax.plot(curve[:, 0], curve[:, 1], "k:" if name == "fm" else "-", lw=1, label=label)
        val = np.asarray(rec.get("val_curve", []))
        if len(val):
            ax.plot(val[:, 0], val[:, 1], "o--", ms=3, label=f"{name} (held-out demos)")
    ax.set_xlabel("outer iteration")
    ax.set_ylabel("IRL loss  sum_t ||z_demo - z_hat||^2")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax.set_title("bi-level IRL")
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
    return png
