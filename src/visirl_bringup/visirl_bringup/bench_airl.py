"""`./visirl bench airl`: what an AIRL / TD-MPC run reached and what the agent costs.

From a run's record (`<out>/<name>.json`, written by `./visirl train airl` and the pipeline's airl stage): the
environment decisions and the wall clock at which success on the evaluation seeds first reached 50 / 80 / 90 %
(or the best it reached). From its checkpoint and replay buffer: the planner's latency per decision (p50 / p95 of
`plan()` over real observations of the agent's own episodes, warm-started as in an episode, on one torch thread)
and the time of one world-model + prior update at the run's batch size. And whether the learned reward tells
progress on the task (`reward_agreement`): over the replay buffer's transitions, the rank correlation of the
discriminator's reward log D - log(1 - D) with the privileged dense reward (which the buffer stores for this
diagnostic; never an input), its mean in each stage of the task, and how well the learned return of an episode
separates the episodes that lifted the cube / put it on the target from the others (ROC AUC; 0.5: not at all).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

LEVELS = (0.5, 0.8, 0.9)


def milestones(record: dict) -> dict:
    """{level: {'step', 'minutes'} or None} at which evaluation success first reached each level, plus 'best'."""
    evals = record.get("evals", [])
    out: dict = {}
    for level in LEVELS:
        hit = next((e for e in evals if e["success"] >= level - 1e-9), None)
        out[f"{int(level * 100)}%"] = None if hit is None else {"step": hit["step"],
                                                                 "minutes": round(hit["seconds"] / 60, 1)}
    best = max(evals, key=lambda e: (e["success"], -e["step"]), default=None)
    out["best"] = None if best is None else {"success": best["success"], "step": best["step"],
                                             "minutes": round(best["seconds"] / 60, 1), "episodes": best["episodes"]}
    return out


def plan_latency(agent, buffer_obs: np.ndarray, decisions: int = 300) -> dict:
    """p50 / p95 (ms) of agent.plan over consecutive observations of stored episodes (warm start as in use)."""
    times = []
    e = 0
    while len(times) < decisions:
        agent.reset()
        for obs in buffer_obs[e % len(buffer_obs)][:-1]:
            t0 = time.perf_counter()
            agent.plan(obs, explore=False)
            times.append(1000 * (time.perf_counter() - t0))
        e += 1
    return {"p50_ms": round(float(np.percentile(times, 50)), 1), "p95_ms": round(float(np.percentile(times, 95)), 1),
            "decisions": len(times)}


def update_time(agent, buffer: dict, batch_size: int, updates: int = 40) -> dict:
    """Median time (ms) of one world-model + prior update on batches of the stored episodes (on a copy of the
    agent: the updates use the stored dense reward, and the figures measured after this one are the agent's)."""
    import copy

    import torch

    from visirl_learning.airl import Buffer

    agent = copy.deepcopy(agent)

    obs = buffer["obs"].numpy()
    b = Buffer(len(obs), obs.shape[1] - 1, obs.shape[2], buffer["action"].shape[2])
    b.load(buffer)
    rng = np.random.default_rng(0)
    times = []
    for _ in range(updates):
        o, a, d = (torch.from_numpy(x) for x in b.sample(rng, batch_size, agent.cfg.horizon))
        t0 = time.perf_counter()
        agent.update(o, a, d)
        times.append(1000 * (time.perf_counter() - t0))
    return {"median_ms": round(float(np.median(times[5:])), 1), "updates": updates, "batch_size": batch_size}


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

    from visirl_tools.stats import auc, spearman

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

    from visirl_tools.stats import auc, spearman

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
        gain = (m.q_all(z[:, :upto], moved).mean(0) - m.q_all(z[:, :upto], act[:, :upto]).mean(0)).double()
        ret = torch.empty(N, T, dtype=torch.float64)
        for t in range(T - 1, -1, -1):
            g = r[:, t] + gamma * g
            ret[:, t] = g
    qs, gs = q[:, :upto].numpy().ravel(), ret[:, :upto].numpy().ravel()
    spread = float(np.std(gs)) or 1.0
    placed_later = [(dense[:, t:].max(1).values >= STAGES[3][1]).numpy() for t in (0, upto // 2)]
    aucs = [auc(q[:, t].numpy(), lab) for t, lab in zip((0, upto // 2), placed_later)]
    rnd = lambda v: None if v is None or not np.isfinite(v) else round(float(v), 3)  # noqa: E731
    return {"episodes": int(N), "decisions": int(upto), "spearman": rnd(spearman(qs, gs)),
            "relative_error": rnd(np.mean(np.abs(qs - gs)) / spread), "q_mean": rnd(qs.mean()),
            "return_mean": rnd(gs.mean()), "reward_head_spearman": rnd(spearman(r_hat.numpy().ravel(),
                                                                                r.numpy().ravel())),
            "perturbed_higher": rnd((gain > 0).double().mean()), "perturbed_gain": rnd(gain.mean()),
            "auc_on_target_t0": rnd(aucs[0]), f"auc_on_target_t{upto // 2}": rnd(aucs[1]),
            "on_target_episodes": int(placed_later[0].sum())}


def add_airl_bench_parser(bench_verbs) -> None:
    p = bench_verbs.add_parser("airl", help="AIRL / TD-MPC: steps and wall clock to 50/80/90 %% success, plan "
                                           "latency, update time", description=__doc__.split("\n\n")[0])
    p.add_argument("--run", nargs="+", required=True, type=Path,
                   help="run records (<out>/<name>.json of ./visirl train airl); the checkpoint and buffer beside each")
    p.add_argument("--decisions", type=int, default=300, help="planner calls timed per run (default %(default)s)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default %(default)s)")
    p.add_argument("--reward-on", type=Path, metavar="RUN.json",
                   help="also score each run's learned reward on the replay buffer of this run (e.g. the privileged "
                        "reference's, which holds more placements)")
    p.add_argument("--json", type=Path, help="write the figures to this JSON file")
    p.set_defaults(func=cmd_bench_airl)


def _load_buffer(stem: Path) -> dict:
    from visirl_tools.checkpoint import CheckpointError, load_bundle

    tensors, _ = load_bundle(stem.parent / f"{stem.name}_buffer.safetensors", "airl_buffer")
    buf = {k[len("extra/"):]: v for k, v in tensors.items() if k.startswith("extra/")}
    if not len(buf.get("obs", [])):
        raise CheckpointError(f"{stem}_buffer.safetensors: an empty replay buffer")
    return buf


def _print_agreement(ra: dict, where: str) -> None:
    fmt = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
    print(f"  learned reward against the task ({where}, last {ra['episodes']} episodes): Spearman "
          f"{ra['spearman']:.2f} with the dense reward; mean per stage "
          + ", ".join(f"{k} {fmt(v['mean_reward'])} ({v['transitions']})" for k, v in ra["stages"].items())
          + f"; episode return AUC: lifted {fmt(ra['auc_lifted'])} ({ra['lifted_episodes']} episodes), "
          f"on target {fmt(ra['auc_on_target'])} ({ra['on_target_episodes']})")


def cmd_bench_airl(args) -> int:
    import torch

    from visirl_learning.airl import load_airl
    from visirl_tools.checkpoint import CheckpointError

    torch.set_num_threads(args.threads)
    rows = []
    other = None
    if args.reward_on is not None:
        try:
            other = _load_buffer(args.reward_on.with_suffix(""))
        except CheckpointError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
    for path in args.run:
        try:
            record = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            print(f"error: {path}: not a readable run record ({exc})", file=sys.stderr)
            return 1
        stem = path.with_suffix("")
        try:
            agent, disc, _actions, meta = load_airl(stem.with_suffix(".safetensors"))
            buf = _load_buffer(stem)
        except CheckpointError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        if other is not None and other["obs"].shape[2] != buf["obs"].shape[2]:
            print(f"error: {args.reward_on}: its buffer has {other['obs'].shape[2]} observation features, "
                  f"{path} {buf['obs'].shape[2]}", file=sys.stderr)
            return 1
        row = {"run": str(path), "reward": record["config"]["airl"]["reward"], "decisions": record["step"],
               "episodes": record["episodes"], "minutes": round(record["seconds"] / 60, 1),
               "milestones": milestones(record), "plan": plan_latency(agent, buf["obs"].numpy(), args.decisions),
               "update": update_time(agent, buf, record["config"]["airl"]["batch_size"]), "threads": args.threads,
               "reward_agreement": reward_agreement(disc, buf),
               "value_agreement": value_agreement(agent, disc, buf, record["config"]["airl"]["reward"])}
        if other is not None:
            row["reward_agreement_on"] = {"run": str(args.reward_on), **reward_agreement(disc, other)}
        rows.append(row)
        m = row["milestones"]
        reached = ", ".join(f"{k} at {v['step']} decisions / {v['minutes']} min" if v else f"{k} not reached"
                            for k, v in m.items() if k != "best")
        best = m["best"]
        print(f"{path}: reward {row['reward']}, {row['decisions']} decisions ({row['episodes']} episodes) in "
              f"{row['minutes']} min; {reached}; best "
              + (f"{100 * best['success']:.0f} % at {best['step']} decisions / {best['minutes']} min" if best else "-")
              + f"; plan p50 {row['plan']['p50_ms']} ms, p95 {row['plan']['p95_ms']} ms; update "
              f"{row['update']['median_ms']} ms (batch {row['update']['batch_size']}, {args.threads} thread(s))")
        _print_agreement(row["reward_agreement"], "its own buffer")
        va = row["value_agreement"]
        fmt = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
        half = [k for k in va if k.startswith("auc_on_target_t") and k != "auc_on_target_t0"][0]
        print(f"  its Q against the returns that followed (first {va['decisions']} decisions of the last "
              f"{va['episodes']} episodes): Spearman {fmt(va['spearman'])}, mean error {fmt(va['relative_error'])} "
              f"of the returns' spread (Q {fmt(va['q_mean'])}, return {fmt(va['return_mean'])}); reward head "
              f"Spearman {fmt(va['reward_head_spearman'])}; actions + noise 0.5 rated higher {fmt(va['perturbed_higher'])} "
              f"(mean change of Q {fmt(va['perturbed_gain'])}); AUC of Q for 'on target later': at t=0 "
              f"{fmt(va['auc_on_target_t0'])}, at t={half[len('auc_on_target_t'):]} {fmt(va[half])} "
              f"({va['on_target_episodes']} episodes)")
        if other is not None:
            _print_agreement(row["reward_agreement_on"], f"the buffer of {args.reward_on}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0
