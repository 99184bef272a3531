"""Baselines on the same data as IRL (no rclpy): behaviour cloning, and feature-matching IRL.

Behaviour cloning: an MLP from what the policy sees (keypoints, joints, last joint change) to the relative
command du, regressed on the demonstrations' 5 Hz steps (all 6 phases of the 30 Hz bags).

Feature matching (Abbeel & Ng 2004, the projection method) on the features of the `weighted` cost:
f_t = squared distance of each keypoint's x and y to the demo's final keypoints. The cost is linear,
c = sum_t w . f_t; each iteration plans every demo's start under the current w through the learned dynamics,
takes the planned trajectories' feature expectations mu_i, projects mu_bar towards the experts' mu_E, and sets
w = mu_bar - mu_E (features the planner collects more of than the expert become costly), clipped at 0. The
result is saved as a `weighted` cost checkpoint, so the MPC uses it like a learned one.

Conditioned demo replay: each demonstration's 5 Hz command trajectory (padded with its last command) is
regressed, linearly with a ridge, on its scene's start keypoints (x, y of all K, standardised); a new scene's
start keypoints give a command trajectory that is replayed open loop. The keypoints of the arm are the same in
every scene at the start, so in effect it regresses on where the objects' keypoints are. It asks how much of the
task the keypoints and 20 demos carry without any dynamics, cost or feedback.
"""

from __future__ import annotations

import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from torch import nn

from visirl_learning.config import BcConfig, FmConfig, ReplayConfig  # noqa: F401  (re-exported)
from visirl_compute.checkpoint import CheckpointError, load_checkpoint, restore, save_checkpoint

BC_KIND = "bc"
REPLAY_KIND = "replay"


class BcPolicy(nn.Module):
    """du = MLP(z / image size, q, q - q_prev), inputs and outputs standardised (buffers)."""

    def __init__(self, num_keypoints: int, image_size: int, hidden: int = 128):
        super().__init__()
        self.k, self.image_size = num_keypoints, image_size
        d = 3 * num_keypoints + 18
        self.net = nn.Sequential(nn.Linear(d, hidden), nn.SiLU(), nn.Linear(hidden, hidden), nn.SiLU(),
                                 nn.Linear(hidden, 8))
        for name, n in (("x_mean", d), ("y_mean", 8)):
            self.register_buffer(name, torch.zeros(n))
        for name, n in (("x_std", d), ("y_std", 8)):
            self.register_buffer(name, torch.ones(n))

    def features(self, z, q, q_prev):
        z = z.clone()
        z[..., :2] = z[..., :2] / self.image_size
        return torch.cat([z.flatten(-2), q, q - q_prev], -1)

    def forward(self, z, q, q_prev):
        x = (self.features(z, q, q_prev) - self.x_mean) / self.x_std
        return self.net(x) * self.y_std + self.y_mean


def train_bc(seqs, out: str | Path, cfg: BcConfig, image_size: int, progress: bool = True) -> dict:
    from tqdm import tqdm

    from visirl_dynamics.data import make_windows

    w = make_windows(seqs, 1)
    z, q, qp, du = (torch.from_numpy(a) for a in (w.z[:, 0], w.q[:, 1], w.q[:, 0], w.du[:, 0]))
    torch.manual_seed(cfg.seed)
    policy = BcPolicy(z.shape[1], image_size, cfg.hidden)
    with torch.no_grad():
        x = policy.features(z, q, qp)
        policy.x_mean.copy_(x.mean(0))
        policy.x_std.copy_(x.std(0).clamp_min(1e-4))
        policy.y_mean.copy_(du.mean(0))
        policy.y_std.copy_(du.std(0).clamp_min(1e-4))
    optim = torch.optim.Adam(policy.parameters(), lr=cfg.lr)
    curve = []
    t0 = time.monotonic()
    for step in tqdm(range(cfg.iterations), desc="train bc", unit="it", disable=not progress, file=sys.stderr):
        idx = torch.from_numpy(np.random.default_rng([cfg.seed, step]).integers(0, len(z), cfg.batch_size))
        loss = ((policy(z[idx], q[idx], qp[idx]) - du[idx]) / policy.y_std).pow(2).mean()
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
        if step % 10 == 0:
            curve.append([step, float(loss.detach())])
    record = {"config": asdict(cfg), "samples": len(z), "curve": curve, "seconds": time.monotonic() - t0}
    save_checkpoint(out, BC_KIND, policy, {"bc": asdict(cfg), "num_keypoints": int(z.shape[1]),
                                           "image_size": image_size}, cfg.iterations, optim, extra={"record": record})
    return record


def load_bc(path: str | Path) -> BcPolicy:
    tensors, meta = load_checkpoint(path, BC_KIND)
    try:
        c = meta["config"]
        policy = BcPolicy(int(c["num_keypoints"]), int(c["image_size"]), int(c["bc"]["hidden"]))
        restore(tensors, meta, policy, restore_rng=False)
    except (KeyError, TypeError, RuntimeError) as exc:
        raise CheckpointError(f"{path}: not a usable BC checkpoint ({str(exc).splitlines()[0][:100]})") from None
    policy.eval()
    return policy


# --- feature matching ------------------------------------------------------------------------


def _features(z: torch.Tensor, goal_final: torch.Tensor, image_size: int) -> torch.Tensor:
    """Sum over steps 1.. of the weighted cost's features: (D, K, 2)."""
    return ((z[:, 1:, :, :2] - goal_final[:, None, :, :2]) / image_size).pow(2).sum(1)


def train_fm(dynamics, demos, out: str | Path, cfg: FmConfig, irl_cfg=None, progress: bool = True) -> dict:
    """Returns the record (feature distance and IRL loss per iteration); writes a `weighted` cost checkpoint."""
    from tqdm import tqdm

    from visirl_planner.config import MpcConfig
    from visirl_planner.costs import Goal
    from visirl_planner.registry import make_cost
    from visirl_planner.registry import CHECKPOINT_KIND
    from visirl_learning.irl import BilevelIrl, IrlConfig
    from visirl_planner.mpc import GradientMPC, PlanState

    n, k, horizon = dynamics.cfg.image_size, demos.z.shape[2], demos.z.shape[1] - 1
    goal = Goal(demos.z[:, 1:])
    mu_e = _features(demos.z, goal.final(), n).mean(0)
    cost = make_cost("weighted", num_keypoints=k)
    planner = GradientMPC(dynamics, MpcConfig(horizon=horizon, iterations=cfg.plan_iterations, lr=cfg.plan_lr))
    irl_cfg = irl_cfg or IrlConfig(cost="weighted")
    scorer = BilevelIrl(dynamics, cost, irl_cfg, horizon)
    state = PlanState(demos.z[:, 0], demos.q[:, 0], demos.q[:, 0])
    mu_bar, record = None, {"curve": [], "feature_distance": []}
    t0 = time.monotonic()
    for it in tqdm(range(cfg.iterations), desc="train fm", unit="it", disable=not progress, file=sys.stderr):
        record["curve"].append([it, float(scorer.loss(demos, create_graph=False).detach())])
        du = planner.plan(state, cost, goal).du
        with torch.no_grad():
            z, _ = dynamics.rollout(state.z, state.q, state.q_prev, du)
            mu = _features(z, goal.final(), n).mean(0)
            if mu_bar is None:
                mu_bar = mu
            else:  # projection of mu_E onto the line through mu_bar and mu
                d = mu - mu_bar
                mu_bar = mu_bar + (torch.sum(d * (mu_e - mu_bar)) / torch.sum(d * d).clamp_min(1e-12)) * d
            w = (mu_bar - mu_e).clamp_min(0)
            cost.phi.copy_(w / w.max().clamp_min(1e-12))  # scale-free: the planner sees relative weights
            record["feature_distance"].append([it, float((mu_e - mu_bar).norm())])
    record["curve"].append([cfg.iterations, float(scorer.loss(demos, create_graph=False).detach())])
    record["seconds"] = time.monotonic() - t0
    record["config"] = {"cost": "fm", "fm": asdict(cfg)}
    config = {"irl": asdict(irl_cfg), "cost": "weighted", "cost_kwargs": {}, "num_keypoints": k, "image_size": n,
              "horizon": horizon, "method": "feature_matching"}
    save_checkpoint(out, CHECKPOINT_KIND, cost, config, cfg.iterations, extra={"record": record})
    return record


# --- conditioned demo replay -------------------------------------------------------------------


class DemoReplay(nn.Module):
    """commands (T, 8) = ([1, (z0_xy - mean) / std] @ weights).reshape(T, 8); all buffers."""

    def __init__(self, num_keypoints: int, steps: int):
        super().__init__()
        self.k, self.steps = num_keypoints, steps
        d = 2 * num_keypoints
        self.register_buffer("x_mean", torch.zeros(d))
        self.register_buffer("x_std", torch.ones(d))
        self.register_buffer("weights", torch.zeros(d + 1, steps * 8, dtype=torch.float64))

    def features(self, z0: np.ndarray) -> np.ndarray:
        """(..., K, 3) start keypoints -> (..., 2K + 1) regression inputs."""
        x = (np.asarray(z0, dtype=np.float64)[..., :2].reshape(*np.shape(z0)[:-2], -1)
             - self.x_mean.numpy()) / self.x_std.numpy()
        return np.concatenate([np.ones((*x.shape[:-1], 1)), x], -1)

    def commands(self, z0: np.ndarray) -> np.ndarray:
        """The command trajectory (T, 8) for a scene whose first keypoints are z0 (K, 3)."""
        if np.shape(z0) != (self.k, 3):
            raise ValueError(f"DemoReplay: start keypoints must be ({self.k}, 3), got {np.shape(z0)}")
        return (self.features(z0) @ self.weights.numpy()).reshape(self.steps, 8)


def _ridge(x: np.ndarray, y: np.ndarray, lam: float) -> np.ndarray:
    reg = lam * np.eye(x.shape[1])
    reg[0, 0] = 0.0  # the intercept is not shrunk
    return np.linalg.solve(x.T @ x + reg, x.T @ y)


def fit_replay(seqs, out: str | Path, cfg: ReplayConfig) -> dict:
    """Fit on demo sequences (one per demo, 5 Hz), choose the ridge by leave-one-out, write the checkpoint;
    returns the record (leave-one-out error per ridge, the one kept)."""
    from visirl_planner.task_frame import landmarks

    if len(seqs) < 2:
        raise ValueError(f"replay: needs at least 2 demonstrations (leave-one-out), got {len(seqs)}")
    ks = sorted({int(s.z.shape[1]) for s in seqs})
    if len(ks) > 1:
        raise ValueError(f"demonstrations have different numbers of keypoints: K in {ks}")
    t = max(len(s) for s in seqs)
    u = np.stack([np.concatenate([s.u, np.repeat(s.u[-1:], t - len(s), 0)]) for s in seqs]).reshape(len(seqs), -1)
    model = DemoReplay(ks[0], t)
    raw = np.stack([s.z[0, :, :2].reshape(-1) for s in seqs]).astype(np.float64)
    model.x_mean.copy_(torch.from_numpy(raw.mean(0)).float())
    model.x_std.copy_(torch.from_numpy(raw.std(0) + 1e-3).float())
    x = model.features(np.stack([s.z[0] for s in seqs]))
    # The grasp pose decides the task: the ridge is chosen by the leave-one-out error of the arm command at each
    # demo's grasp step (visirl_planner.task_frame.landmarks: the fingers began to close; the last step if never).
    grasp = [landmarks(s.q)[0] for s in seqs]
    loo, loo_all = {}, {}
    for lam in cfg.ridges:
        errs, errs_all = [], []
        for i in range(len(x)):
            keep = np.arange(len(x)) != i
            pred = (x[i] @ _ridge(x[keep], u[keep], lam)).reshape(t, 8)
            target = u[i].reshape(t, 8)
            errs.append(float(np.abs(pred[grasp[i], :7] - target[grasp[i], :7]).mean()))
            errs_all.append(float(np.abs(pred - target).mean()))
        loo[lam], loo_all[lam] = float(np.mean(errs)), float(np.mean(errs_all))
    best = min(loo, key=loo.get)
    model.weights.copy_(torch.from_numpy(_ridge(x, u, best)))
    record = {"config": asdict(cfg), "demos": len(seqs), "steps": t, "ridge": best,
              "loo_grasp_command_error_rad": {str(k): round(v, 5) for k, v in loo.items()},
              "loo_command_error_rad": {str(k): round(v, 5) for k, v in loo_all.items()}}
    save_checkpoint(out, REPLAY_KIND, model, {"replay": asdict(cfg), "num_keypoints": ks[0], "steps": t}, 0,
                    extra={"record": record})
    return record


def load_replay(path: str | Path) -> DemoReplay:
    tensors, meta = load_checkpoint(path, REPLAY_KIND)
    try:
        c = meta["config"]
        model = DemoReplay(int(c["num_keypoints"]), int(c["steps"]))
        restore(tensors, meta, model, restore_rng=False)
    except (KeyError, TypeError, RuntimeError) as exc:
        raise CheckpointError(f"{path}: not a usable replay checkpoint ({str(exc).splitlines()[0][:100]})") from None
    return model
