"""The keypoint-space dynamics model (torch, no rclpy).

f(z_t, q_t, q_t-1, du_t) -> (z_t+1, q_t+1): an ensemble of MLPs that predict the change of keypoints and
joints from the keypoints, the joints, the last joint change (q_t - q_t-1: the arm's velocity) and the
action du_t: the relative command u_t - q_t[:8] (`actions="joint"`), or the end-effector action of
visirl_description.actions (`actions="cartesian"`, 5 values). The keypoints z are image keypoints (x px,
y px, intensity) or 3D points in the base frame (m), `DynamicsConfig.state`. With `joint_prior` (joint
actions) the joints are predicted as q_t + du_t (the position controller's target) plus a learned correction. Inputs and outputs are standardised with statistics of the
training data, kept as buffers (so they travel in the checkpoint). Members have their own weights, stacked
as (E, in, out) tensors, so all of them run in one batched matmul per layer.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from visirl_dynamics.config import DynamicsConfig

NUM_JOINTS = 9
NUM_ACTIONS = 8  # joint actions; cartesian ones have CARTESIAN_ACTIONS
CARTESIAN_ACTIONS = 5


def action_dim(cfg: DynamicsConfig) -> int:
    """Length of the model's action: 8 relative joint commands, or the 5-value end-effector action."""
    return NUM_ACTIONS if cfg.actions == "joint" else CARTESIAN_ACTIONS


class DynamicsModel(nn.Module):
    def __init__(self, cfg: DynamicsConfig):
        super().__init__()
        self.cfg = cfg
        k = cfg.num_keypoints
        self.action_dim = action_dim(cfg)
        self.in_dim = 3 * k + 2 * NUM_JOINTS + self.action_dim
        self.out_dim = 3 * k + NUM_JOINTS
        dims = [self.in_dim] + [cfg.hidden] * cfg.layers + [self.out_dim]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for a, b in zip(dims[:-1], dims[1:]):
            w = torch.empty(cfg.ensemble, a, b)
            for e in range(cfg.ensemble):
                nn.init.kaiming_uniform_(w[e].T, a=math.sqrt(5))  # nn.Linear's default init, per member
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(torch.zeros(cfg.ensemble, 1, b)))
        with torch.no_grad():  # start near "no change": small last layer
            self.weights[-1].mul_(0.1)
        for name, n in (("in_mean", self.in_dim), ("out_mean", self.out_dim)):
            self.register_buffer(name, torch.zeros(n))
        for name, n in (("in_std", self.in_dim), ("out_std", self.out_dim)):
            self.register_buffer(name, torch.ones(n))
        # prior: state change = du @ prior (q + du for the joints; both fingers follow the finger command)
        prior = torch.zeros(self.action_dim, self.out_dim)
        if cfg.joint_prior and cfg.actions == "joint":
            for j in range(7):
                prior[j, 3 * k + j] = 1.0
            prior[7, 3 * k + 7] = prior[7, 3 * k + 8] = 1.0
        self.register_buffer("prior", prior, persistent=False)

    # --- features ----------------------------------------------------------------------------

    @property
    def uses_prior(self) -> bool:
        return bool(self.cfg.joint_prior and self.cfg.actions == "joint")

    def z_units(self) -> torch.Tensor:
        """(3,) size of one unit of each keypoint coordinate in the model's input scale: image keypoints
        divided by the image size (intensity as it is), 3D points in m as they are."""
        n = 1.0 if self.cfg.state == "points" else float(self.cfg.image_size)
        return self.in_mean.new_tensor([n, n, 1.0])

    @property
    def error_unit(self) -> str:
        """The unit keypoint errors are reported in: px (image x/y) or cm (3D points)."""
        return "cm" if self.cfg.state == "points" else "px"

    def keypoint_error(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """Distance (..., K) between keypoints a and b (..., K, 3) in `error_unit`: the image x/y distance (px),
        or the 3D distance of points (cm)."""
        if self.cfg.state == "points":
            return 100.0 * (a - b).norm(dim=-1)
        return (a[..., :2] - b[..., :2]).norm(dim=-1)

    def _features(self, z: torch.Tensor, q: torch.Tensor, q_prev: torch.Tensor, du: torch.Tensor) -> torch.Tensor:
        return torch.cat([(z / self.z_units().to(z)).flatten(-2), q, q - q_prev, du], dim=-1)

    def set_normalization(self, z, q, q_prev, du, z_next, q_next) -> None:
        """Statistics of inputs and of the predicted changes, from training transitions (flat batches)."""
        with torch.no_grad():
            x = self._features(z, q, q_prev, du)
            y = torch.cat([((z_next - z) / self.z_units().to(z)).flatten(-2), q_next - q], dim=-1) - du @ self.prior
            self.in_mean.copy_(x.mean(0))
            self.in_std.copy_(x.std(0).clamp_min(1e-4))
            self.out_mean.copy_(y.mean(0))
            self.out_std.copy_(y.std(0).clamp_min(1e-5))

    # --- prediction --------------------------------------------------------------------------

    def _mlp(self, x: torch.Tensor) -> torch.Tensor:
        """(E, B, in) standardised -> (E, B, out) standardised changes."""
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = torch.nn.functional.silu(x)
        return x

    def _split(self, y: torch.Tensor, z: torch.Tensor, q: torch.Tensor, du: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        y = y * self.out_std + self.out_mean + du @ self.prior
        k = self.cfg.num_keypoints
        dz = y[..., : 3 * k].unflatten(-1, (k, 3)) * self.z_units().to(z)
        return z + dz, q + y[..., 3 * k:]

    def step_members(self, z, q, q_prev, du) -> tuple[torch.Tensor, torch.Tensor]:
        """Each member on its own inputs: (E, B, K, 3), (E, B, 9) x2, (E, B, 8) -> (E, B, K, 3), (E, B, 9)."""
        x = (self._features(z, q, q_prev, du) - self.in_mean) / self.in_std
        return self._split(self._mlp(x), z, q, du)

    def forward(self, z, q, q_prev, du) -> tuple[torch.Tensor, torch.Tensor]:
        """Ensemble-mean prediction: z (B, K, 3) px, q (B, 9), q_prev (B, 9), du (B, 8) -> (z', q')."""
        x = (self._features(z, q, q_prev, du) - self.in_mean) / self.in_std
        y = self._mlp(x.unsqueeze(0).expand(self.cfg.ensemble, *x.shape)).mean(0)
        return self._split(y, z, q, du)

    def folded(self) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """The ensemble mean as ONE wide MLP, for fast planning of a few states: the members' folded weights
        (folded_members) side by side in the first layer, block-diagonal in the hidden ones, summed by the
        last. Same function as forward(), fewer operations."""
        ws, bs = self.folded_members()
        if len(ws) == 1:
            return [ws[0].sum(0)], [bs[0].sum((0, 1))]
        e = self.cfg.ensemble
        wide_w = [ws[0].permute(1, 0, 2).reshape(ws[0].shape[1], e * ws[0].shape[2])]
        wide_b = [bs[0].reshape(-1)]
        for w, b in zip(ws[1:-1], bs[1:-1]):
            wide_w.append(torch.block_diag(*w))
            wide_b.append(b.reshape(-1))
        wide_w.append(ws[-1].reshape(e * ws[-1].shape[1], ws[-1].shape[2]))
        wide_b.append(bs[-1].sum((0, 1)))
        return wide_w, wide_b

    def folded_members(self) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """Per-member folded weights (E, a, b) and biases (E, 1, b): standardisation folded in, the last layer
        scaled by 1/E so that the members' outputs SUM to the ensemble mean. Cheaper than the wide block-diagonal
        form when many states are rolled out at once (IRL batches, CEM)."""
        k, e = self.cfg.num_keypoints, self.cfg.ensemble
        px = self.z_units().repeat(k)
        in_scale = torch.cat([1.0 / px, self.in_mean.new_ones(self.in_dim - 3 * k)])
        out_scale = torch.cat([self.out_std[: 3 * k] * px, self.out_std[3 * k:]])
        out_shift = torch.cat([self.out_mean[: 3 * k] * px, self.out_mean[3 * k:]])
        ws, bs = list(self.weights), list(self.biases)
        ws[0] = ws[0] * (in_scale / self.in_std)[None, :, None]
        bs[0] = bs[0] - torch.einsum("i,eio->eo", self.in_mean / self.in_std, self.weights[0])[:, None]
        ws[-1] = ws[-1] * out_scale / e
        bs[-1] = (bs[-1] * out_scale + out_shift) / e
        return ws, bs

    def _folded_cached(self) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """folded(), reused while no parameter or buffer has changed and none needs gradients."""
        tensors = list(self.parameters()) + list(self.buffers())
        if any(t.requires_grad for t in self.parameters()):
            return self.folded()
        key = tuple(t._version for t in tensors) + tuple(t.data_ptr() for t in tensors)
        if getattr(self, "_fold_key", None) != key:
            with torch.no_grad():
                self._fold = self.folded()
            self._fold_key = key
        return self._fold

    def rollout(self, z0, q0, q_prev0, du) -> tuple[torch.Tensor, torch.Tensor]:
        """Open loop: z0 (B, K, 3), q0 (B, 9), q_prev0 (B, 9), du (B, H, 8) -> z (B, H+1, K, 3), q (B, H+1, 9).

        Differentiable in du (and in the start state); index 0 is the start state. Ensemble mean, with the
        wide folded weights (equal to forward() step by step, up to rounding). The state is kept as one
        vector s = (z flat, q); the joints' last change q_t - q_t-1 is the previous step's predicted change.
        """
        members = self.cfg.ensemble > 1 and z0.shape[0] >= 4  # many states: per-member matmuls win
        return self._unroll(z0, q0, q_prev0, du, members, None)

    def _unroll(self, z0, q0, q_prev0, du, members: bool, pre: list | None):
        """The rollout loop; `pre` (wide form only) collects each step's hidden pre-activations."""
        k, e = self.cfg.num_keypoints, self.cfg.ensemble
        ws, bs = self.folded_members() if members else self._folded_cached()
        last = len(ws) - 1
        s = torch.cat([z0.flatten(-2), q0], dim=-1)
        dq = q0 - q_prev0
        states = [s]
        prior = du @ self.prior if self.uses_prior else None  # (B, H, out), all steps at once
        for t in range(du.shape[1]):
            h = torch.cat([s, dq, du[:, t]], dim=-1)
            if members:
                h = h.expand(e, -1, -1)
            acts = []
            for i, (w, b) in enumerate(zip(ws, bs)):
                h = torch.baddbmm(b, h, w) if members else torch.addmm(b, h, w)
                if i < last:
                    acts.append(h)
                    h = torch.nn.functional.silu(h)
            if members:
                h = h.sum(0)
            if pre is not None:
                pre.append(acts)
            if prior is not None:
                h = h + prior[:, t]
            s = s + h
            dq = h[:, 3 * k:]
            states.append(s)
        traj = torch.stack(states, 1)
        return traj[..., : 3 * k].unflatten(-1, (k, 3)), traj[..., 3 * k:]

    # --- hand-written reverse mode, for planning (no autograd graph: ~2x faster per gradient) ---------

    @torch.no_grad()
    def rollout_cached(self, z0, q0, q_prev0, du):
        """rollout() without autograd (wide form), keeping what `rollout_vjp` needs: (z, q, cache)."""
        pre: list = []
        z, q = self._unroll(z0, q0, q_prev0, du, False, pre)
        return z, q, (self._folded_cached()[0], pre)

    @torch.no_grad()
    def rollout_vjp(self, cache, grad_z: torch.Tensor, grad_q: torch.Tensor) -> torch.Tensor:
        """d(scalar)/d(du) (B, H, 8), given its gradients w.r.t. the rollout's z (B, H+1, K, 3) and q (B, H+1, 9).

        Reverse mode through the wide MLP by hand: for s_t+1 = s_t + y_t, dq_t+1 = y_t[q] with y_t =
        MLP([s_t, dq_t, du_t]) (+ du_t @ prior), carrying lambda = dC/ds and mu = dC/d(dq) backwards.
        """
        ws, pre = cache
        k = self.cfg.num_keypoints
        n_s = 3 * k + NUM_JOINTS
        g_state = torch.cat([grad_z.flatten(-2), grad_q], dim=-1)  # (B, H+1, n_s)
        steps = g_state.shape[1] - 1
        wts = [w.t() for w in ws]
        lam = g_state[:, steps]
        mu = torch.zeros_like(grad_q[:, 0])
        grads, gys = [None] * steps, [None] * steps
        for t in range(steps - 1, -1, -1):
            gy = lam.clone()
            gy[:, 3 * k:] += mu
            gys[t] = gy
            g = gy
            for i in range(len(ws) - 1, -1, -1):
                g = g @ wts[i]
                if i > 0:
                    g = torch.ops.aten.silu_backward(g, pre[t][i - 1])
            grads[t] = g[:, n_s + NUM_JOINTS:]
            lam = g_state[:, t] + lam + g[:, :n_s]
            mu = g[:, n_s:n_s + NUM_JOINTS]
        out = torch.stack(grads, 1)
        if self.uses_prior:  # the prior's share, for all steps in one product
            out = out + torch.stack(gys, 1) @ self.prior.t()
        return out
