"""The adversarial reward (no rclpy): a discriminator of state transitions, expert against agent.

Shaped form (AIRL, Fu et al. 2018): f(s, s') = g(s) + gamma h(s') - h(s), g a state reward, h a shaping
potential. GAIL form: f(s, s') = an MLP of (s, s'). Either is trained by binary cross-entropy, demonstration
transitions labelled 1 and the agent's 0, with an optional R1 gradient penalty on the demonstration inputs
(`grad_penalty`, the usual cure for a discriminator that gets to ~100 % accuracy and stops informing).

What stands in for log pi: AIRL's discriminator is D = exp f / (exp f + pi(a|s)) and its reward
log D - log(1 - D) = f - log pi(a|s). An MPPI planner has no tractable pi(a|s) of the action it executes, and the
transition s -> s' already carries the action's effect, so pi is taken as a constant (uniform over the action
box), which the logit's bias absorbs: D = sigmoid(f) and the reward r = log D - log(1 - D) is f itself
(`reward` computes it from D, the tests check the two agree). The agent learns from `agent_reward`: r
standardised by running statistics (`normalize`), clipped to +-`reward_clip`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
import torch.nn.functional as F

FORMS = ("shaped", "gail")


@dataclass(frozen=True)
class DiscriminatorConfig:
    """The transition discriminator and its optimiser (see the module docstring)."""

    form: str = "shaped"
    """'shaped' (AIRL's g(s) + gamma h(s') - h(s)) or 'gail' (an MLP of (s, s'))."""
    hidden: int = 128
    """Hidden width of g and h (or of the GAIL MLP)."""
    lr: float = 3e-4
    """Adam learning rate."""
    grad_penalty: float = 1.0
    """Weight of the R1 penalty |grad_x f|^2 on demonstration inputs (0: none; 10 kept the discriminator at
    ~60 % accuracy in a development run, see docs/experiments)."""
    discount: float = 0.95
    """gamma of the shaped form (the agent's discount)."""
    reward_clip: float = 5.0
    """Rewards are clipped to [-reward_clip, reward_clip]."""
    batch_size: int = 128
    """Transitions of each class per update."""
    normalize: bool = True
    """Standardise the rewards the agent learns from by a running mean and standard deviation (momentum
    0.01) before the clip: the logits' scale drifts as the discriminator trains, and the planner's temperature
    and the agent's losses expect a steady one."""

    def __post_init__(self):
        if self.form not in FORMS:
            raise ValueError(f"DiscriminatorConfig.form must be one of {', '.join(FORMS)}, got {self.form!r}")
        if self.hidden < 1 or self.lr <= 0 or self.grad_penalty < 0 or self.reward_clip <= 0 or self.batch_size < 1:
            raise ValueError("DiscriminatorConfig: hidden and batch_size >= 1, lr and reward_clip > 0, "
                             "grad_penalty >= 0")
        if not 0 < self.discount <= 1:
            raise ValueError("DiscriminatorConfig.discount must be in (0, 1]")


def _net(inp: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inp, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(), nn.Linear(hidden, 1))


class Discriminator(nn.Module):
    """f(s, s') over state features (D,); see the module docstring."""

    def __init__(self, state_dim: int, cfg: DiscriminatorConfig | None = None):
        super().__init__()
        self.cfg = cfg or DiscriminatorConfig()
        self.state_dim = state_dim
        if self.cfg.form == "shaped":
            self.g = _net(state_dim, self.cfg.hidden)
            self.h = _net(state_dim, self.cfg.hidden)
        else:
            self.f = _net(2 * state_dim, self.cfg.hidden)
        self.optim = torch.optim.Adam(self.parameters(), lr=self.cfg.lr)
        self.register_buffer("r_mean", torch.zeros(()))
        self.register_buffer("r_var", torch.ones(()))

    def logit(self, s: torch.Tensor, s2: torch.Tensor) -> torch.Tensor:
        """f(s, s') (...,): the logit of D = P(expert | s -> s')."""
        if self.cfg.form == "shaped":
            return (self.g(s) + self.cfg.discount * self.h(s2) - self.h(s)).squeeze(-1)
        return self.f(torch.cat([s, s2], dim=-1)).squeeze(-1)

    @torch.no_grad()
    def reward(self, s: torch.Tensor, s2: torch.Tensor) -> torch.Tensor:
        """r = log D - log(1 - D) with D = sigmoid(f), clipped (equal to f where not clipped)."""
        f = self.logit(s, s2)
        r = F.logsigmoid(f) - F.logsigmoid(-f)
        return r.clamp(-self.cfg.reward_clip, self.cfg.reward_clip)

    @torch.no_grad()
    def agent_reward(self, s: torch.Tensor, s2: torch.Tensor, update_stats: bool = True) -> torch.Tensor:
        """The reward the agent learns from: log D - log(1 - D), standardised by its running statistics (which
        this batch updates unless `update_stats` is False: a diagnostic) when `normalize`, then clipped."""
        f = self.logit(s, s2)
        r = F.logsigmoid(f) - F.logsigmoid(-f)
        if self.cfg.normalize and torch.isfinite(r).all():
            if update_stats:
                self.r_mean.lerp_(r.mean(), 0.01)
                self.r_var.lerp_(((r - self.r_mean) ** 2).mean(), 0.01)
            r = (r - self.r_mean) / self.r_var.clamp_min(1e-6).sqrt()
        return r.clamp(-self.cfg.reward_clip, self.cfg.reward_clip)

    def update(self, expert_s, expert_s2, agent_s, agent_s2) -> dict[str, float]:
        """One BCE step (expert 1, agent 0) with the R1 penalty; returns loss, accuracy and mean logits.
        FloatingPointError (nothing updated) on non-finite inputs or loss."""
        for x in (expert_s, expert_s2, agent_s, agent_s2):
            if not torch.isfinite(x).all():
                raise FloatingPointError("a discriminator batch with NaN or inf")
        expert_s = expert_s.clone().requires_grad_(self.cfg.grad_penalty > 0)
        expert_s2 = expert_s2.clone().requires_grad_(self.cfg.grad_penalty > 0)
        fe = self.logit(expert_s, expert_s2)
        fa = self.logit(agent_s, agent_s2)
        bce = (F.binary_cross_entropy_with_logits(fe, torch.ones_like(fe))
               + F.binary_cross_entropy_with_logits(fa, torch.zeros_like(fa)))
        loss = bce
        penalty = torch.zeros(())
        if self.cfg.grad_penalty > 0:
            grads = torch.autograd.grad(fe.sum(), [expert_s, expert_s2], create_graph=True)
            penalty = sum(gr.pow(2).sum(-1) for gr in grads).mean()
            loss = loss + self.cfg.grad_penalty * penalty
        if not torch.isfinite(loss):
            raise FloatingPointError("a non-finite discriminator loss")
        self.optim.zero_grad(set_to_none=True)
        loss.backward()
        self.optim.step()
        with torch.no_grad():
            acc = 0.5 * ((fe > 0).float().mean() + (fa < 0).float().mean())
        return {"disc_loss": float(bce.detach()), "disc_accuracy": float(acc), "grad_penalty": float(penalty.detach()),
                "logit_expert": float(fe.detach().mean()), "logit_agent": float(fa.detach().mean())}
