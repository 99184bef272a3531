"""TD-MPC (Hansen et al. 2022/2024), re-implemented for this CPU (torch, no rclpy).

The world model (TD-MPC2's architecture, smaller):
  encoder     h(o) -> latent z (SimNorm: softmax over groups of `simnorm_dim`)
  dynamics    d(z, a) -> z' (SimNorm)
  reward      R(z, a) -> r
  values      an ensemble of `num_q` Q(z, a), with Polyak-averaged targets (tau)
  prior       pi(z): a tanh-Gaussian policy that seeds the planner and bootstraps the values
Trained on sub-trajectories of `horizon` + 1 steps: latent consistency (the rolled-out latent against the encoded
next observation, coefficient 20), reward (0.1) and value (0.1) losses, each step weighted rho^t (rho 0.5). The
prior maximises Q plus a little entropy (scaled by the running size of Q), plus (a MoDem-style addition) a
behaviour-cloning term on demonstration rows (`bc_coef`), so that it stays near the expert early on.
Differences from TD-MPC2, for this CPU and this task: rewards and values are plain regressions (no two-hot
bins); Q targets use the minimum of the ensemble; there is no task embedding.

Planning is MPPI in the latent space: `num_samples` action sequences of `horizon` steps (`num_pi_trajs` of them
from the prior), scored by the sum of discounted predicted rewards plus the discounted value at the end;
`iterations` rounds refit a Gaussian to the `num_elites` best (weights exp(temperature x (value - best))); the
mean is warm-started from the previous decision's plan shifted by one step. The values at the end are weighed
by the same warm-up as the prior's loss (`q_warmup`), and the plan acts only where it is trusted
(`plan_gate`): after the warm-up, and where its pessimistic value beats the prior's mean actions by a margin;
elsewhere the prior acts, so the planner cannot do worse than the prior by the agent's own estimate.

Any reward plugs in: `update(batch)` takes the batch's rewards, computed by the caller when the batch is sampled
(the discriminator's, or a privileged reference) — never stored in the world model.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn
import torch.nn.functional as F


@dataclass(frozen=True)
class TdmpcConfig:
    """The TD-MPC agent: world-model sizes, planner, losses and optimiser."""

    latent_dim: int = 64
    """Latent state size (a multiple of simnorm_dim)."""
    enc_dim: int = 128
    """Hidden width of the encoder."""
    mlp_dim: int = 256
    """Hidden width of the dynamics, reward, value and prior networks."""
    simnorm_dim: int = 8
    """Group size of the SimNorm softmax on the latent."""
    num_q: int = 2
    """Q functions in the ensemble."""
    horizon: int = 3
    """Planning and training horizon (decisions)."""
    num_samples: int = 128
    """MPPI action sequences per iteration."""
    num_pi_trajs: int = 16
    """Of those, sequences from the prior (the rest from the MPPI Gaussian)."""
    iterations: int = 4
    """MPPI iterations per decision."""
    num_elites: int = 32
    """Elite sequences the Gaussian is refitted to."""
    temperature: float = 0.5
    """MPPI weight exp(temperature x (value - best value)) of an elite."""
    min_std: float = 0.05
    """Smallest MPPI standard deviation."""
    max_std: float = 2.0
    """MPPI standard deviation at the start of each decision."""
    plan_q: str = "mean"
    """How the planner values a sequence's last latent: the Q ensemble's mean (TD-MPC2) or its min (pessimistic:
    actions on which the Q functions disagree, off the data, count less)."""
    plan_gate: bool = True
    """The executed action (outside training: `plan(explore=False)`) is the plan's only where the plan is trusted,
    else the prior's mean: not before the Q warm-up has ended (`q_warmup`: until then the prior's own loss
    ignores Q), and then only where the plan's pessimistic value (the Q ensemble's min, the prior's mean at the
    end) beats that of the prior's mean action sequence by `plan_margin`. Training explores with the plan, as
    TD-MPC does (the values learn about the planner's actions). False: always the plan."""
    plan_margin: float = 0.0
    """Margin by which the plan's pessimistic value must beat the prior's (plan_gate), in units of the running
    size of Q (`TdmpcAgent.q_scale`): 0 asks only that it be higher; more trusts the values less."""
    discount: float = 0.95
    """Per-decision discount gamma."""
    rho: float = 0.5
    """Weight rho^t of step t of the horizon in the losses."""
    tau: float = 0.01
    """Polyak rate of the target Q networks."""
    lr: float = 3e-4
    """Adam learning rate."""
    enc_lr_scale: float = 0.3
    """The encoder's learning rate relative to lr."""
    grad_clip: float = 20.0
    """Gradient-norm clip of the world-model update."""
    consistency_coef: float = 20.0
    """Weight of the latent consistency loss."""
    reward_coef: float = 0.1
    """Weight of the reward loss."""
    value_coef: float = 0.1
    """Weight of the value (TD) loss."""
    entropy_coef: float = 1e-4
    """Entropy bonus of the prior (relative to the running size of Q)."""
    bc_coef: float = 1.0
    """Behaviour-cloning weight of the prior on demonstration rows (0: plain TD-MPC)."""
    q_warmup: int = 10000
    """Updates over which the weight of Q in the prior's loss rises linearly from 0 to 1 (0: from the start).
    The values start untrained: a prior that maximises them at once unlearns its behaviour cloning."""
    log_std_min: float = -5.0
    """Smallest log standard deviation of the prior."""
    log_std_max: float = 1.0
    """Largest log standard deviation of the prior."""

    def __post_init__(self):
        if self.latent_dim % self.simnorm_dim:
            raise ValueError("TdmpcConfig: latent_dim must be a multiple of simnorm_dim")
        if min(self.latent_dim, self.enc_dim, self.mlp_dim, self.num_q, self.horizon, self.iterations) < 1:
            raise ValueError("TdmpcConfig: sizes, num_q, horizon and iterations must be >= 1")
        if not 0 <= self.num_pi_trajs < self.num_samples or not 1 <= self.num_elites <= self.num_samples:
            raise ValueError("TdmpcConfig: need 0 <= num_pi_trajs < num_samples and 1 <= num_elites <= num_samples")
        if not 0 < self.discount < 1 or not 0 < self.rho <= 1 or not 0 < self.tau <= 1:
            raise ValueError("TdmpcConfig: discount in (0, 1), rho and tau in (0, 1]")
        if self.q_warmup < 0 or self.bc_coef < 0:
            raise ValueError("TdmpcConfig: q_warmup and bc_coef must be >= 0")
        if self.plan_margin < 0:
            raise ValueError("TdmpcConfig: plan_margin must be >= 0")
        if self.plan_q not in ("mean", "min"):
            raise ValueError(f"TdmpcConfig: plan_q is mean or min, not {self.plan_q!r}")
        if self.min_std <= 0 or self.max_std < self.min_std or self.temperature <= 0 or self.lr <= 0:
            raise ValueError("TdmpcConfig: need 0 < min_std <= max_std, temperature > 0 and lr > 0")


PLANNER_FIELDS = ("horizon", "num_samples", "num_pi_trajs", "iterations", "num_elites", "temperature", "min_std",
                  "max_std", "plan_q", "plan_gate", "plan_margin")
"""TdmpcConfig fields that only the planner reads: a trained agent can plan with other values (`./visirl eval
--airl-planner`); the horizon also sets how far a decision looks ahead through the learned latent dynamics."""


def with_planner(cfg: TdmpcConfig, overrides: dict) -> TdmpcConfig:
    """`cfg` with planner fields (PLANNER_FIELDS) replaced; ValueError naming any other field or a bad value."""
    other = sorted(set(overrides) - set(PLANNER_FIELDS))
    if other:
        raise ValueError(f"planner: {', '.join(other)} are not planner settings (those are: {', '.join(PLANNER_FIELDS)})")
    from visirl_compute.configs import from_mapping

    return from_mapping(TdmpcConfig, {**asdict(cfg), **overrides})


class SimNorm(nn.Module):
    """Softmax over consecutive groups of `dim` entries (TD-MPC2's simplicial normalisation)."""

    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shape = x.shape
        return F.softmax(x.view(*shape[:-1], -1, self.dim), dim=-1).view(shape)


def mlp(inp: int, hidden: list[int], out: int, last: nn.Module | None = None, dropout: float = 0.0) -> nn.Sequential:
    """Linear -> LayerNorm -> Mish blocks, then a plain Linear (and `last`)."""
    layers: list[nn.Module] = []
    dims = [inp, *hidden]
    for i in range(len(hidden)):
        layers += [nn.Linear(dims[i], dims[i + 1]), nn.LayerNorm(dims[i + 1]), nn.Mish()]
        if dropout and i == 0:
            layers.append(nn.Dropout(dropout))
    layers.append(nn.Linear(dims[-1], out))
    if last is not None:
        layers.append(last)
    return nn.Sequential(*layers)


def td_target(reward: torch.Tensor, next_value: torch.Tensor, discount: float) -> torch.Tensor:
    """r + gamma V(s'): the one-step TD target (fixed-horizon episodes: no terminal states)."""
    return reward + discount * next_value


class WorldModel(nn.Module):
    """Encoder, latent dynamics, reward, Q ensemble (+ targets) and prior; see the module docstring."""

    def __init__(self, obs_dim: int, act_dim: int, cfg: TdmpcConfig):
        super().__init__()
        self.obs_dim, self.act_dim, self.cfg = obs_dim, act_dim, cfg
        L, H = cfg.latent_dim, cfg.mlp_dim
        self.encoder = mlp(obs_dim, [cfg.enc_dim], L, SimNorm(cfg.simnorm_dim))
        self.dynamics = mlp(L + act_dim, [H, H], L, SimNorm(cfg.simnorm_dim))
        self.reward = mlp(L + act_dim, [H, H], 1)
        self.pi = mlp(L, [H, H], 2 * act_dim)
        self.qs = nn.ModuleList([mlp(L + act_dim, [H, H], 1, dropout=0.01) for _ in range(cfg.num_q)])
        for q in self.qs:  # zero-initialised heads: values start at 0 (as TD-MPC2)
            nn.init.zeros_(q[-1].weight)
            nn.init.zeros_(q[-1].bias)
        nn.init.zeros_(self.reward[-1].weight)
        nn.init.zeros_(self.reward[-1].bias)
        self.target_qs = copy.deepcopy(self.qs).requires_grad_(False)

    def next(self, z, a):
        return self.dynamics(torch.cat([z, a], dim=-1))

    def r(self, z, a):
        return self.reward(torch.cat([z, a], dim=-1)).squeeze(-1)

    def q_all(self, z, a, target: bool = False) -> torch.Tensor:
        """(num_q, ...) values of every Q function (or of the targets)."""
        za = torch.cat([z, a], dim=-1)
        return torch.stack([q(za).squeeze(-1) for q in (self.target_qs if target else self.qs)])

    def policy(self, z, sample: bool = True, generator: torch.Generator | None = None
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(action in [-1, 1], its log-probability, the squashed mean) of the tanh-Gaussian prior; the noise
        from `generator` (the planner's own) or the global RNG."""
        mean, log_std = self.pi(z).chunk(2, dim=-1)
        log_std = self.cfg.log_std_min + 0.5 * (self.cfg.log_std_max - self.cfg.log_std_min) * (torch.tanh(log_std) + 1)
        eps = torch.randn(mean.shape, generator=generator) if sample else torch.zeros_like(mean)
        pre = mean + eps * log_std.exp()
        log_prob = (-0.5 * eps.pow(2) - log_std - 0.5 * np.log(2 * np.pi)).sum(-1)
        action = torch.tanh(pre)
        log_prob = log_prob - torch.log(F.relu(1 - action.pow(2)) + 1e-6).sum(-1)
        return action, log_prob, torch.tanh(mean)

    @torch.no_grad()
    def soft_update(self) -> None:
        tau = self.cfg.tau
        for p, tp in zip(self.qs.parameters(), self.target_qs.parameters()):
            tp.lerp_(p, tau)


class TdmpcAgent:
    """The world model, its optimisers and the MPPI planner. `plan(obs)` answers one decision;
    `update(batch)` does one gradient step of the model and one of the prior."""

    def __init__(self, obs_dim: int, act_dim: int, cfg: TdmpcConfig | None = None, seed: int = 0):
        self.cfg = cfg or TdmpcConfig()
        torch.manual_seed(seed)
        self.model = WorldModel(obs_dim, act_dim, self.cfg)
        m = self.model
        self.optim = torch.optim.Adam([
            {"params": m.encoder.parameters(), "lr": self.cfg.lr * self.cfg.enc_lr_scale},
            {"params": [*m.dynamics.parameters(), *m.reward.parameters(), *m.qs.parameters()]},
        ], lr=self.cfg.lr)
        self.pi_optim = torch.optim.Adam(m.pi.parameters(), lr=self.cfg.lr, eps=1e-5)
        self.q_scale = 1.0  # running size of Q, scales the prior's loss (TD-MPC2's RunningScale, simplified)
        self.updates = 0  # prior updates so far (the Q warm-up)
        self.generator = torch.Generator().manual_seed(seed + 1)
        self._prev_mean: torch.Tensor | None = None
        self.acted = {"plan": 0, "prior": 0}  # which acted, decision by decision (plan_gate), since construction
        self.last_acted = ""

    @property
    def q_weight(self) -> float:
        """How far the Q warm-up has got: 0 at the start, 1 after `q_warmup` prior updates (1 with no warm-up).
        The prior's loss and the planner's terminal values weigh Q by it."""
        return min(1.0, self.updates / self.cfg.q_warmup) if self.cfg.q_warmup else 1.0

    # --- planning ---------------------------------------------------------------------------

    def reset(self) -> None:
        """A new episode: the planner is not warm-started from the last one."""
        self._prev_mean = None

    def _rewards_ahead(self, z: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, float]:
        """The discounted predicted rewards (N,) of action sequences (H, N, A) from latents z (N, L), the last
        latent and the discount at the end."""
        m, gamma = self.model, self.cfg.discount
        total, disc = torch.zeros(z.shape[0]), 1.0
        for t in range(actions.shape[0]):
            total = total + disc * m.r(z, actions[t])
            z = m.next(z, actions[t])
            disc *= gamma
        return total, z, disc

    @torch.no_grad()
    def estimate_value(self, z: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """(N,) discounted predicted return of action sequences (H, N, A) from latents z (N, L), with the
        Q of the prior's action at the end (the ensemble's mean, or its min: `plan_q`)."""
        total, z, disc = self._rewards_ahead(z, actions)
        a, _, _ = self.model.policy(z, generator=self.generator)
        q = self.model.q_all(z, a)
        return total + disc * self.q_weight * (q.min(0).values if self.cfg.plan_q == "min" else q.mean(0))

    @torch.no_grad()
    def pessimistic_value(self, z: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """(N,) estimate_value's return with the Q ensemble's min and the prior's mean at the end (no sampling):
        what the gate (plan_gate) compares."""
        total, z, disc = self._rewards_ahead(z, actions)
        _, _, mu = self.model.policy(z, generator=self.generator)
        return total + disc * self.q_weight * self.model.q_all(z, mu).min(0).values

    @torch.no_grad()
    def _prior_sequence(self, z: torch.Tensor) -> torch.Tensor:
        """(H, 1, A) the prior's mean actions rolled out through the latent dynamics from z (1, L)."""
        seq = []
        for _ in range(self.cfg.horizon):
            _, _, mu = self.model.policy(z, generator=self.generator)
            seq.append(mu)
            z = self.model.next(z, mu)
        return torch.stack(seq)

    @torch.no_grad()
    def plan(self, obs: np.ndarray, explore: bool = False) -> np.ndarray:
        """The action (A,) for observation features obs (D,): MPPI (see the module docstring); explore adds the
        final Gaussian's noise to the chosen action (training)."""
        cfg, m = self.cfg, self.model
        H, N, Np, A = cfg.horizon, cfg.num_samples, cfg.num_pi_trajs, m.act_dim
        z = m.encoder(torch.as_tensor(obs, dtype=torch.float32).reshape(1, -1))
        if cfg.plan_gate and not explore and self.q_weight < 1.0:
            # Inside the Q warm-up the gate trusts no plan: the prior's mean acts, and MPPI is not run for it
            # (the same action as planning and refusing, ~5x cheaper).
            self._prev_mean = None
            return self._act_with_prior(z, explore)
        actions = torch.empty(H, N, A)
        if Np:
            zp = z.expand(Np, -1)
            for t in range(H):
                actions[t, :Np], _, _ = m.policy(zp, generator=self.generator)
                zp = m.next(zp, actions[t, :Np])
        z = z.expand(N, -1)
        mean = torch.zeros(H, A)
        std = torch.full((H, A), cfg.max_std)
        if self._prev_mean is not None:
            mean[:-1] = self._prev_mean[1:]
        g = self.generator
        for _ in range(cfg.iterations):
            noise = torch.randn(H, N - Np, A, generator=g)
            actions[:, Np:] = (mean.unsqueeze(1) + std.unsqueeze(1) * noise).clamp(-1, 1)
            value = torch.nan_to_num(self.estimate_value(z, actions), nan=-1e9)
            elite = torch.topk(value, cfg.num_elites).indices
            elite_value, elite_actions = value[elite], actions[:, elite]
            score = torch.exp(cfg.temperature * (elite_value - elite_value.max()))
            score = score / score.sum()
            mean = (score.view(1, -1, 1) * elite_actions).sum(1)
            std = ((score.view(1, -1, 1) * (elite_actions - mean.unsqueeze(1)).pow(2)).sum(1)).sqrt()
            std = std.clamp(cfg.min_std, cfg.max_std)
        pick = torch.multinomial(score, 1, generator=g).item()
        action = elite_actions[0, pick]
        self._prev_mean = mean
        if cfg.plan_gate and not explore and not self._plan_trusted(z[:1], elite_actions[:, pick:pick + 1]):
            return self._act_with_prior(z[:1], explore)
        self._note("plan")
        if explore:
            action = (action + std[0] * torch.randn(A, generator=g)).clamp(-1, 1)
        return action.numpy().astype(np.float64)

    def _plan_trusted(self, z: torch.Tensor, plan: torch.Tensor) -> bool:
        """The gate past the Q warm-up (inside it `plan` acts with the prior and plans nothing): the plan
        (H, 1, A) beats the prior's mean sequence from z (1, L) by plan_margin x q_scale in pessimistic value."""
        prior = self._prior_sequence(z)
        gain = float(self.pessimistic_value(z, plan)[0] - self.pessimistic_value(z, prior)[0])
        return gain > self.cfg.plan_margin * self.q_scale

    def _act_with_prior(self, z: torch.Tensor, explore: bool) -> np.ndarray:
        a, _, mu = self.model.policy(z, generator=self.generator)
        self._note("prior")
        return (a if explore else mu)[0].numpy().astype(np.float64)

    def _note(self, who: str) -> None:
        self.acted[who] += 1
        self.last_acted = who

    @torch.no_grad()
    def prior_action(self, obs: np.ndarray, sample: bool = True) -> np.ndarray:
        """The prior's action (A,) (its mean when sample is False): cheap exploration and a reference."""
        z = self.model.encoder(torch.as_tensor(obs, dtype=torch.float32).reshape(1, -1))
        a, _, mu = self.model.policy(z, generator=self.generator)
        return (a if sample else mu)[0].numpy().astype(np.float64)

    # --- learning ---------------------------------------------------------------------------

    def update(self, obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor,
               demo: torch.Tensor | None = None, demo_action: torch.Tensor | None = None) -> dict[str, float]:
        """One update on sub-trajectories: obs (B, H+1, D), action (B, H, A), reward (B, H), demo (B,) bool rows
        from the demonstrations, demo_action (B, H, A) their actions (the BC target of the prior). Returns the losses; raises
        FloatingPointError (nothing updated) if the batch or a loss is not finite."""
        cfg, m = self.cfg, self.model
        if not (torch.isfinite(obs).all() and torch.isfinite(action).all() and torch.isfinite(reward).all()):
            raise FloatingPointError("a batch with NaN or inf (observations, actions or rewards)")
        H = action.shape[1]
        weights = cfg.rho ** torch.arange(H, dtype=torch.float32)
        m.train()
        with torch.no_grad():
            next_z = m.encoder(obs[:, 1:])  # (B, H, L)
            next_a, _, _ = m.policy(next_z)
            targets = td_target(reward, m.q_all(next_z, next_a, target=True).min(0).values, cfg.discount)
        z = m.encoder(obs[:, 0])
        zs = [z]
        consistency = 0.0
        for t in range(H):
            z = m.next(z, action[:, t])
            consistency = consistency + weights[t] * F.mse_loss(z, next_z[:, t])
            zs.append(z)
        zt = torch.stack(zs[:-1], dim=1)  # (B, H, L)
        qs = m.q_all(zt, action)  # (num_q, B, H)
        r_pred = m.r(zt, action)
        reward_loss = ((r_pred - reward).pow(2).mean(0) * weights).sum()
        value_loss = ((qs - targets.unsqueeze(0)).pow(2).mean((0, 1)) * weights).sum()
        loss = (cfg.consistency_coef * consistency + cfg.reward_coef * reward_loss + cfg.value_coef * value_loss) / H
        if not torch.isfinite(loss):
            raise FloatingPointError("a non-finite world-model loss")
        self.optim.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(m.parameters(), cfg.grad_clip)
        self.optim.step()
        pi_info = self._update_pi(zt.detach(), demo, demo_action)
        m.soft_update()
        m.eval()
        return {"consistency": float(consistency.detach()), "reward_loss": float(reward_loss.detach()),
                "value_loss": float(value_loss.detach()), "grad_norm": float(grad_norm), **pi_info}

    def _update_pi(self, zt: torch.Tensor, demo: torch.Tensor | None, demo_action: torch.Tensor | None) -> dict:
        cfg, m = self.cfg, self.model
        H = zt.shape[1]
        weights = cfg.rho ** torch.arange(H, dtype=torch.float32)
        m.qs.requires_grad_(False)
        a, log_prob, mu = m.policy(zt)
        q = m.q_all(zt, a).mean(0)  # (B, H)
        self.q_scale = 0.99 * self.q_scale + 0.01 * max(float(q.detach().abs().mean()), 1.0)
        q_weight = self.q_weight
        self.updates += 1
        pi_loss = ((-(cfg.entropy_coef * -log_prob + q_weight * q) / self.q_scale).mean(0) * weights).sum() / H
        bc = torch.zeros(())
        if cfg.bc_coef > 0 and demo is not None and bool(demo.any()):
            bc = (mu[demo] - demo_action[demo]).pow(2).mean()
            pi_loss = pi_loss + cfg.bc_coef * bc
        self.pi_optim.zero_grad(set_to_none=True)
        pi_loss.backward()
        torch.nn.utils.clip_grad_norm_(m.pi.parameters(), cfg.grad_clip)
        self.pi_optim.step()
        m.qs.requires_grad_(True)
        return {"pi_loss": float(pi_loss.detach()), "bc_loss": float(bc.detach()), "q_mean": float(q.detach().mean()),
                "q_weight": q_weight}

    def pretrain_prior(self, obs: torch.Tensor, actions: torch.Tensor, iterations: int, batch_size: int,
                       rng: np.random.Generator) -> list[float]:
        """Behaviour cloning of the prior (and the encoder) on demonstration pairs obs (N, D), actions (N, A):
        MSE of the squashed mean. Returns the loss every iteration."""
        m = self.model
        opt = torch.optim.Adam([*m.encoder.parameters(), *m.pi.parameters()], lr=self.cfg.lr * 3)
        curve = []
        for _ in range(iterations):
            idx = torch.as_tensor(rng.integers(0, len(obs), batch_size))
            _, _, mu = m.policy(m.encoder(obs[idx]))
            loss = (mu - actions[idx]).pow(2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            curve.append(float(loss.detach()))
        return curve
