"""How well an AIRL / TD-MPC agent's learned parts follow the task (no rclpy; `bench airl` prints them, the
trainer logs them at every evaluation).

- `reward_agreement`: does the discriminator's reward follow the privileged dense reward (which the replay buffer
  stores for this diagnostic only; never an input)?
- `value_agreement`: does the agent's Q follow the returns its own episodes then got, and how exploitable is it
  by a search over actions?
"""

from __future__ import annotations

import numpy as np

STAGES = (("far from the cube", -np.inf, 0.5), ("near it, not lifted", 0.5, 1.5), ("lifted", 1.5, 4.5),
          ("on the target", 4.5, np.inf))
"""Stages of a state by its privileged dense reward (agent_env.dense_reward): reach alone is at most 1, a held
lifted cube adds at least 1 (with the reach then ~0.8), the target at least 2 more."""


def reward_agreement(disc, buffer: dict, max_episodes: int = 1000) -> dict:
    """Does the discriminator's reward follow the task? On the last `max_episodes` episodes of the buffer
    (obs (N, T + 1, D), dense (N, T): the dense reward of each new state): Spearman's rho of the learned reward of
    each transition with the dense reward, the learned reward's mean per stage (STAGES), and the ROC AUC of each
    episode's learned return for 'lifted the cube' and 'put it on the target' at some step."""
    import torch

    from visirl_compute.stats import auc, spearman

    obs = buffer["obs"][-max_episodes:]
    dense = buffer["dense"][-max_episodes:].numpy().astype(np.float64)
    with torch.no_grad():
        r = disc.reward(obs[:, :-1].reshape(-1, obs.shape[2]), obs[:, 1:].reshape(-1, obs.shape[2]))
    r = r.numpy().astype(np.float64).reshape(dense.shape)
    stages = {}
    for name, lo, hi in STAGES:
        inside = (dense >= lo) & (dense < hi)
        stages[name] = {"transitions": int(inside.sum()),
                        "mean_reward": round(float(r[inside].mean()), 3) if inside.any() else None}
    ret, peak = r.sum(1), dense.max(1)
    lifted, placed = peak >= STAGES[2][1], peak >= STAGES[3][1]
    aucs = {k: auc(ret, label) for k, label in (("auc_lifted", lifted), ("auc_on_target", placed))}
    return {"episodes": int(len(dense)), "spearman": round(spearman(r.ravel(), dense.ravel()), 3),
            "stages": stages, "lifted_episodes": int(lifted.sum()), "on_target_episodes": int(placed.sum()),
            **{k: None if v is None else round(v, 3) for k, v in aucs.items()}}


def value_agreement(agent, disc, buffer: dict, reward: str, max_episodes: int = 300, upto: int = 20) -> dict:
    """Does the agent's Q follow what its own episodes then got? On the last `max_episodes` episodes of the
    buffer, for each decision t < `upto`: Q(s_t, a_t) (the ensemble's mean) against the return that followed,
    G_t = sum_k gamma^k r_(t+k) over the rest of the episode + gamma^(T - t) Q(s_T, prior(s_T)) (its own
    bootstrap at the last state, weight <= gamma^(T - upto)), r the reward the agent learns from (the dense
    reward, or the discriminator's standardised, clipped reward at its current statistics). Spearman's rho and
    the mean absolute error relative to the spread of G; the same for the reward head against r (one step);
    the ROC AUC of Q at t = 0 and t = upto // 2 for 'the episode puts the cube on the target later'; and how Q
    rates actions off the data (the executed ones plus noise of std 0.5, as the planner samples): the fraction
    rated above the executed action and the mean change of Q."""
    import torch

    from visirl_compute.stats import auc, spearman

    obs, act = buffer["obs"][-max_episodes:], buffer["action"][-max_episodes:]
    dense = buffer["dense"][-max_episodes:]
    N, T = dense.shape
    upto = min(upto, T)
    m, gamma = agent.model, agent.cfg.discount
    with torch.no_grad():
        if reward == "privileged":
            r = dense.double()
        else:
            r = disc.agent_reward(obs[:, :-1].reshape(N * T, -1), obs[:, 1:].reshape(N * T, -1),
                                  update_stats=False).reshape(N, T).double()
        z = m.encoder(obs.reshape(N * (T + 1), -1)).reshape(N, T + 1, -1)
        q = m.q_all(z[:, :-1], act).mean(0).double()  # (N, T)
        r_hat = m.r(z[:, :-1], act).double()
        _a, _lp, mu = m.policy(z[:, -1], sample=False)
        g = m.q_all(z[:, -1], mu).mean(0).double()  # (N,) the bootstrap at s_T
        # Off the data: the executed actions moved by Gaussian noise (std 0.5 of the [-1, 1] range), as the
        # planner's samples are; a Q that rates most of them above what was done invites the planner to exploit it.
        noise = torch.randn(act[:, :upto].shape, generator=torch.Generator().manual_seed(0))
        moved = (act[:, :upto] + 0.5 * noise).clamp(-1, 1)
        gain = m.q_all(z[:, :upto], moved).mean(0).double() - q[:, :upto]
        ret = torch.empty(N, T, dtype=torch.float64)
        for t in range(T - 1, -1, -1):
            g = r[:, t] + gamma * g
            ret[:, t] = g
    qs, gs = q[:, :upto].numpy().ravel(), ret[:, :upto].numpy().ravel()
    spread = float(np.std(gs)) or 1.0
    placed_later = [(dense[:, t:].max(1).values >= STAGES[3][1]).numpy() for t in (0, upto // 2)]
    aucs = [auc(q[:, t].numpy(), lab) for t, lab in zip((0, upto // 2), placed_later)]
    rnd = lambda v: None if v is None or not np.isfinite(float(v)) else round(float(v), 3)  # noqa: E731
    return {"episodes": int(N), "decisions": int(upto), "spearman": rnd(spearman(qs, gs)),
            "relative_error": rnd(np.mean(np.abs(qs - gs)) / spread), "q_mean": rnd(qs.mean()),
            "return_mean": rnd(gs.mean()), "reward_head_spearman": rnd(spearman(r_hat.numpy().ravel(),
                                                                                r.numpy().ravel())),
            "perturbed_higher": rnd((gain > 0).double().mean()), "perturbed_gain": rnd(gain.mean()),
            "auc_on_target_t0": rnd(aucs[0]), f"auc_on_target_t{upto // 2}": rnd(aucs[1]),
            "on_target_episodes": int(placed_later[0].sum())}
