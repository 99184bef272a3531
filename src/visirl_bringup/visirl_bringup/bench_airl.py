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

# The diagnostics live beside the trainer, which logs them during training too (re-exported here).
from visirl_learning.diagnostics import STAGES, reward_agreement, value_agreement  # noqa: F401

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
    from visirl_compute.checkpoint import CheckpointError, load_bundle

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
    from visirl_compute.checkpoint import CheckpointError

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
