"""AIRL with TD-MPC (the paper's section 5): a reward learned by a transition discriminator, expert against agent,
optimised by a TD-MPC agent acting in the simulator (no rclpy).

Loop (`train_airl`, any environment with `reset(seed) -> obs`, `step(a) -> (obs, StepInfo)`):
  0. the prior is behaviour-cloned on the demonstrations; the world model is pre-fitted on them;
  1. fixed-horizon episodes (`episode_steps` decisions, no early termination: variable horizons bias adversarial
     imitation); the first `seed_steps` decisions act with the sampled prior, later ones plan with MPPI and
     exploration noise;
  2. after every decision, `updates_per_step` world-model updates on sub-trajectories drawn `demo_fraction` from
     the demonstrations (seeded and oversampled: MoDem) and the rest from the agent's replay buffer, with rewards
     computed when the batch is drawn, from the current discriminator (never stored), or, in the privileged
     reference run, the privileged dense reward;
  3. every `disc_every` decisions one discriminator step, demonstration transitions against the agent's.
Every `eval_every` decisions the agent (no exploration) runs `eval_episodes` scenes on fixed development seeds
and the simulator's success is logged: the curves (PNG) show discriminator loss and accuracy, the mean learned
reward on expert and agent transitions, and success, against environment steps and wall clock; each evaluation
also logs how the agent's Q compares with the returns that followed in its latest episodes (it overestimates:
docs/experiments/2026-12-18-airl-q-overestimation.md) and how the learned reward ranks against the dense one.

Checkpoints (`<out>/<name>.safetensors`, default airl, atomic, every `checkpoint_every` decisions and at the end) hold the world
model, prior, discriminator, their optimisers, configs, step, wall clock, history and RNG states; the replay buffer
is beside it (`<out>/<name>_buffer.safetensors`). Training resumes from them; the time budget `minutes` counts the
total over all runs. A batch or loss that is not finite is skipped and logged (never applied, never stored).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from visirl_compute.log_once import LogOnce
from visirl_learning.discriminator import Discriminator, DiscriminatorConfig
from visirl_learning.tdmpc import TdmpcAgent, TdmpcConfig
# AirlConfig lives in the torch-free config module (the CLI builds its flags from it without importing torch).
from visirl_learning.config import REWARDS, AirlConfig  # noqa: F401  (re-exported)

CHECKPOINT_KIND = "airl"


class Buffer:
    """Fixed-horizon episodes: obs (N, T + 1, D), action (N, T, A), dense (N, T); a ring of `capacity`."""

    def __init__(self, capacity: int, steps: int, obs_dim: int, act_dim: int):
        self.obs = np.zeros((capacity, steps + 1, obs_dim), np.float32)
        self.action = np.zeros((capacity, steps, act_dim), np.float32)
        self.dense = np.zeros((capacity, steps), np.float32)
        self.size = self.next = 0

    def add(self, obs, action, dense) -> None:
        i = self.next
        self.obs[i], self.action[i], self.dense[i] = obs, action, dense
        self.next = (i + 1) % len(self.obs)
        self.size = min(self.size + 1, len(self.obs))

    def sample(self, rng: np.random.Generator, n: int, horizon: int):
        """n sub-trajectories: obs (n, horizon + 1, D), action (n, horizon, A), dense (n, horizon)."""
        e = rng.integers(0, self.size, n)
        t = rng.integers(0, self.action.shape[1] - horizon + 1, n)
        idx = t[:, None] + np.arange(horizon + 1)
        return self.obs[e[:, None], idx], self.action[e[:, None], idx[:, :-1]], self.dense[e[:, None], idx[:, :-1]]

    def tensors(self, last: int | None = None) -> dict[str, torch.Tensor]:
        """The stored episodes, oldest first (what `load` expects), or only the `last` ones."""
        order = np.arange(self.size) if self.size < len(self.obs) else np.roll(np.arange(self.size), -self.next)
        if last is not None:
            order = order[-last:]
        return {"obs": torch.from_numpy(self.obs[order]), "action": torch.from_numpy(self.action[order]),
                "dense": torch.from_numpy(self.dense[order])}

    def load(self, t: dict[str, torch.Tensor]) -> None:
        n = min(len(t["obs"]), len(self.obs))
        if t["obs"].shape[1:] != self.obs.shape[1:] or t["action"].shape[1:] != self.action.shape[1:]:
            raise ValueError(f"replay buffer of shape {tuple(t['obs'].shape[1:])}, this run's is "
                             f"{tuple(self.obs.shape[1:])}")
        self.obs[:n], self.action[:n], self.dense[:n] = (t[k][-n:].numpy() for k in ("obs", "action", "dense"))
        self.size, self.next = n, n % len(self.obs)


@dataclass
class Run:
    """The mutable state of one training run (what a checkpoint restores)."""

    step: int = 0
    episodes: int = 0
    seconds: float = 0.0
    history: list = field(default_factory=list)
    evals: list = field(default_factory=list)
    skipped: dict = field(default_factory=dict)


def save_airl(path: Path, agent: TdmpcAgent, disc: Discriminator, run: Run, configs: dict, meta: dict) -> None:
    """The checkpoint (see the module docstring), atomically."""
    from visirl_compute.checkpoint import save_bundle

    save_bundle(path, CHECKPOINT_KIND,
                modules={"model": agent.model, "disc": disc},
                optimizers={"optim": agent.optim, "pi_optim": agent.pi_optim, "disc_optim": disc.optim},
                config=configs, step=run.step,
                extra={**meta, "episodes": run.episodes, "seconds": run.seconds, "history": run.history,
                       "evals": run.evals, "skipped": run.skipped, "q_scale": agent.q_scale,
                       "pi_updates": agent.updates},
                extra_tensors={"planner_generator": agent.generator.get_state()})


def load_airl(path: str | Path, restore_rng: bool = False):
    """(agent, discriminator, action config, checkpoint metadata) of an airl checkpoint; CheckpointError (one
    line naming the file) when missing, corrupt, or not an airl checkpoint."""
    from visirl_learning.actions import ActionConfig
    from visirl_compute.checkpoint import CheckpointError, load_bundle
    from visirl_compute.configs import from_mapping

    tensors, meta = load_bundle(path, CHECKPOINT_KIND)
    try:
        cfgs = meta["config"]
        agent = TdmpcAgent(cfgs["obs_dim"], cfgs["act_dim"], from_mapping(TdmpcConfig, cfgs["agent"]))
        disc = Discriminator(cfgs["obs_dim"], from_mapping(DiscriminatorConfig, cfgs["discriminator"]))
        actions = from_mapping(ActionConfig, cfgs["actions"])
        from visirl_compute.checkpoint import restore_bundle

        restore_bundle(tensors, meta, {"model": agent.model, "disc": disc},
                       {"optim": agent.optim, "pi_optim": agent.pi_optim, "disc_optim": disc.optim}, restore_rng)
        agent.generator.set_state(tensors["extra/planner_generator"])
        agent.q_scale = float(meta["extra"].get("q_scale", 1.0))
        agent.updates = int(meta["extra"].get("pi_updates", 0))
    except (KeyError, RuntimeError, ValueError, TypeError) as exc:
        raise CheckpointError(f"{path}: not a usable airl checkpoint ({str(exc).splitlines()[0][:120]})") from None
    agent.model.eval()
    return agent, disc, actions, meta


def _batch_rewards(reward: str, disc: Discriminator, obs: torch.Tensor, dense: torch.Tensor,
                   reward_fn: Callable | None) -> torch.Tensor:
    if reward_fn is not None:
        return reward_fn(obs, dense)
    if reward == "privileged":
        return dense
    return disc.agent_reward(obs[:, :-1], obs[:, 1:])


def evaluate_agent(make_env: Callable, agent: TdmpcAgent, seeds, steps: int, prior: bool = False) -> dict:
    """Success of the agent (no exploration) on the scenes `seeds`: {'success': rate, 'successes': n, ...};
    prior: act with the prior's mean instead of planning (a diagnostic: what planning adds)."""
    env = make_env()
    wins, dense, plan_ms = 0, [], []
    try:
        for seed in seeds:
            obs = env.reset(int(seed))
            agent.reset()
            total = 0.0
            for _ in range(steps):
                t0 = time.perf_counter()
                a = agent.prior_action(obs, sample=False) if prior else agent.plan(obs, explore=False)
                plan_ms.append(1000 * (time.perf_counter() - t0))
                obs, info = env.step(a)
                total += info.dense
                if info.done:
                    break
            wins += bool(info.success)
            dense.append(total)
    finally:
        env.close()
    n = max(len(seeds), 1)
    return {"success": wins / n, "successes": wins, "episodes": len(seeds), "dense_return": float(np.mean(dense)),
            "plan_ms_p50": float(np.percentile(plan_ms, 50)), "plan_ms_p95": float(np.percentile(plan_ms, 95))}


def train_airl(make_env: Callable, demos: dict[str, np.ndarray], out: str | Path, cfg: AirlConfig,
               agent_cfg: TdmpcConfig, disc_cfg: DiscriminatorConfig, action_cfg: dict | None = None,
               meta: dict | None = None, resume: bool = True, progress: bool = True,
               reward_fn: Callable | None = None, log: Callable[[str], None] | None = None,
               name: str = "airl", on_progress: Callable | None = None,
               should_stop: Callable[[], bool] | None = None) -> dict:
    """Train (or resume) an AIRL / TD-MPC agent; returns the final record. Writes `<out>/<name>.safetensors`
    (the agent), `<name>_buffer.safetensors`, `<name>.json` (the record) and `<name>_curves.png`.

    make_env() -> an environment (obs_dim, act_dim, reset(seed), step(a), close()); demos: demo_episodes(...)
    arrays; action_cfg: the ActionConfig as a dict (stored for the policy); meta: what the policy needs to
    rebuild its inputs (detector, image size), stored too; reward_fn(obs (B, H+1, D), dense (B, H)) -> (B, H)
    replaces the reward (tests; a NaN there is a skipped update); on_progress(step, total, loss, metrics) after
    every logged row (trainer_node publishes it); should_stop() is checked after every episode: when true, the
    run checkpoints and returns (a restart resumes)."""
    from tqdm import tqdm

    from visirl_compute.checkpoint import CheckpointError
    from visirl_compute.files import write_json_atomic
    from visirl_compute.configs import to_dict

    log = log or (lambda text: print(f"note: {text}", file=sys.stderr))
    once = LogOnce(log, note="logged once; counted in the history as skipped_{kind}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt, buf_path = out / f"{name}.safetensors", out / f"{name}_buffer.safetensors"
    torch.set_num_threads(cfg.threads)
    env = make_env()
    obs_dim, act_dim = env.obs_dim, env.act_dim
    if demos["obs"].shape[2] != obs_dim or demos["action"].shape[2] != act_dim:
        env.close()
        raise ValueError(f"demonstrations have {demos['obs'].shape[2]} observation features and "
                         f"{demos['action'].shape[2]} action dims, the environment {obs_dim} and {act_dim} "
                         "(recorded with another keypoint count or action space?)")
    if demos["obs"].shape[1] != cfg.episode_steps + 1:
        env.close()
        raise ValueError(f"demonstration episodes have {demos['obs'].shape[1] - 1} steps, episode_steps is "
                         f"{cfg.episode_steps}")
    configs = {"airl": to_dict(cfg), "agent": to_dict(agent_cfg), "discriminator": to_dict(disc_cfg),
               "actions": action_cfg or {}, "obs_dim": obs_dim, "act_dim": act_dim}
    rng = np.random.default_rng(cfg.seed)
    agent = TdmpcAgent(obs_dim, act_dim, agent_cfg, seed=cfg.seed)
    disc = Discriminator(obs_dim, disc_cfg)
    buffer = Buffer(cfg.buffer_episodes, cfg.episode_steps, obs_dim, act_dim)
    run = Run()
    demo_buf = Buffer(len(demos["obs"]), cfg.episode_steps, obs_dim, act_dim)
    for i in range(len(demos["obs"])):
        demo_buf.add(demos["obs"][i], demos["action"][i], demos["dense"][i])
    resumed = False
    if resume and ckpt.exists():
        agent, disc, _, old = load_airl(ckpt, restore_rng=True)
        if old["config"]["obs_dim"] != obs_dim or old["config"]["act_dim"] != act_dim:
            env.close()
            raise CheckpointError(f"{ckpt}: an agent of {old['config']['obs_dim']} observation features, this run "
                                  f"has {obs_dim} (another keypoint count?); --no-resume starts afresh")
        ex = old["extra"]
        run = Run(old["step"], ex["episodes"], ex["seconds"], ex["history"], ex["evals"], ex.get("skipped", {}))
        once.counts.update(run.skipped)
        if buf_path.exists():
            from visirl_compute.checkpoint import load_bundle

            bt, bmeta = load_bundle(buf_path, "airl_buffer")
            buffer.load({k[len("extra/"):]: v for k, v in bt.items() if k.startswith("extra/")})
            rng = np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(run.step,)))
        log(f"resumed {ckpt} at decision {run.step} ({run.episodes} episodes, {run.seconds / 60:.1f} min)")
        resumed = True
    start = time.perf_counter() - run.seconds

    def elapsed() -> float:
        return time.perf_counter() - start

    def out_of_budget() -> bool:
        return ((cfg.minutes > 0 and elapsed() >= cfg.minutes * 60) or (cfg.steps > 0 and run.step >= cfg.steps))

    def checkpoint() -> None:
        run.seconds = elapsed()
        run.skipped = dict(once.counts)
        save_airl(ckpt, agent, disc, run, configs, meta or {})
        from visirl_compute.checkpoint import save_bundle

        save_bundle(buf_path, "airl_buffer", {}, {}, {}, run.step, extra_tensors=buffer.tensors())

    H = agent_cfg.horizon

    def world_batch():
        nd = int(round(cfg.batch_size * cfg.demo_fraction)) if buffer.size else cfg.batch_size
        parts = [demo_buf.sample(rng, nd, H)]
        if cfg.batch_size - nd:
            parts.append(buffer.sample(rng, cfg.batch_size - nd, H))
        o, a, d = (torch.from_numpy(np.concatenate(x)) for x in zip(*parts))
        is_demo = torch.zeros(cfg.batch_size, dtype=torch.bool)
        is_demo[:nd] = True
        return o, a, d, is_demo

    def model_update() -> dict | None:
        o, a, d, is_demo = world_batch()
        r = _batch_rewards(cfg.reward, disc, o, d, reward_fn)
        try:
            if not torch.isfinite(r).all():
                raise FloatingPointError("the reward returned NaN or inf")
            return agent.update(o, a, r, is_demo, a)
        except FloatingPointError as exc:
            once("update", f"skipped a world-model update: {exc}")
            return None

    def disc_update() -> dict | None:
        if not buffer.size:
            return None
        n = disc_cfg.batch_size
        eo, _, _ = demo_buf.sample(rng, n, 1)
        ao, _, _ = buffer.sample(rng, n, 1)
        eo, ao = torch.from_numpy(eo), torch.from_numpy(ao)
        try:
            return disc.update(eo[:, 0], eo[:, 1], ao[:, 0], ao[:, 1])
        except FloatingPointError as exc:
            once("disc", f"skipped a discriminator update: {exc}")
            return None

    def eval_now() -> None:
        seeds = range(cfg.eval_seed, cfg.eval_seed + cfg.eval_episodes)
        t0 = time.perf_counter()
        res = evaluate_agent(make_env, agent, seeds, cfg.eval_steps)
        pri = evaluate_agent(make_env, agent, seeds, cfg.eval_steps, prior=True)
        learned = learned_parts()
        run.evals.append({"step": run.step, "episodes": run.episodes, "seconds": round(elapsed(), 1), **res,
                          "prior_success": pri["success"], **learned,
                          "eval_seconds": round(time.perf_counter() - t0, 1)})
        q = (f"; Q {learned['q_mean']:.1f} against the returns that followed {learned['return_mean']:.1f} "
             f"(Spearman {learned['q_spearman'] if learned['q_spearman'] is not None else '-'})"
             if "q_mean" in learned else "")
        log(f"decision {run.step} ({run.episodes} episodes, {elapsed() / 60:.1f} min): success "
            f"{res['successes']}/{res['episodes']} on seeds {cfg.eval_seed}-{cfg.eval_seed + cfg.eval_episodes - 1}, "
            f"(the prior alone {pri['successes']}/{pri['episodes']}), plan p95 {res['plan_ms_p95']:.0f} ms{q}")

    def learned_parts() -> dict:
        """The agent's Q against the returns that followed in its latest episodes, and the learned reward against
        the dense one (diagnostics.value_agreement / reward_agreement; they change no state, use no shared RNG)."""
        if buffer.size < 5 or reward_fn is not None:  # too few episodes, or a reward the diagnostic cannot recompute
            return {}
        from visirl_learning.diagnostics import reward_agreement, value_agreement

        recent = buffer.tensors(last=100)
        va = value_agreement(agent, disc, recent, cfg.reward, upto=min(20, cfg.episode_steps))
        out = {"q_mean": va["q_mean"], "return_mean": va["return_mean"], "q_spearman": va["spearman"],
               "q_relative_error": va["relative_error"], "q_perturbed_higher": va["perturbed_higher"]}
        if cfg.reward != "privileged":
            out["reward_spearman"] = reward_agreement(disc, recent)["spearman"]
        return out

    if not resumed:
        d_obs = torch.from_numpy(demos["obs"][:, :-1].reshape(-1, obs_dim))
        d_act = torch.from_numpy(demos["action"].reshape(-1, act_dim))
        bc_curve = agent.pretrain_prior(d_obs, d_act, cfg.pretrain_iterations, cfg.batch_size, rng)
        for _ in range(cfg.model_pretrain_iterations):
            model_update()
        run.history.append({"step": 0, "seconds": round(elapsed(), 1), "bc_loss": bc_curve[-1] if bc_curve else None})
        if cfg.eval_episodes:
            eval_now()

    bar = tqdm(total=cfg.steps or None, initial=run.step, desc=f"airl ({cfg.reward})", unit="dec",
               disable=not progress, dynamic_ncols=True)
    last_ckpt, last_eval = run.step, run.step
    acc: dict[str, list] = {}
    try:
        while not out_of_budget() and not (should_stop and should_stop()):
            seed = cfg.train_seed + run.episodes
            o = env.reset(seed)
            agent.reset()
            ep_obs, ep_act, ep_dense = [o], [], []
            success = False
            for _ in range(cfg.episode_steps):
                a = agent.prior_action(o) if run.step < cfg.seed_steps else agent.plan(o, explore=True)
                o, info = env.step(a)
                ep_obs.append(o)
                ep_act.append(a)
                ep_dense.append(info.dense)
                success |= info.success
                run.step += 1
                bar.update(1)
                if run.step == cfg.seed_steps and buffer.size:
                    for _ in range(cfg.seed_steps):
                        model_update()
                if run.step >= cfg.seed_steps and buffer.size:
                    for _ in range(cfg.updates_per_step):
                        info_u = model_update()
                        if info_u:
                            for k, v in info_u.items():
                                acc.setdefault(k, []).append(v)
                if run.step % cfg.disc_every == 0:
                    info_d = disc_update()
                    if info_d:
                        for k, v in info_d.items():
                            acc.setdefault(k, []).append(v)
            ep = np.stack(ep_obs)
            if np.isfinite(ep).all() and np.isfinite(ep_act).all():
                buffer.add(ep, np.stack(ep_act), np.asarray(ep_dense))
            else:
                once("episode", f"dropped episode {run.episodes} (seed {seed}): non-finite observations")
            run.episodes += 1
            acc.setdefault("train_success", []).append(float(success))
            acc.setdefault("dense_return", []).append(float(np.sum(ep_dense)))
            if run.episodes % 5 == 0:
                row = {"step": run.step, "episodes": run.episodes, "seconds": round(elapsed(), 1),
                       **{k: float(np.mean(v)) for k, v in acc.items()}}
                with torch.no_grad():
                    eo, _, _ = demo_buf.sample(rng, 256, 1)
                    ao, _, _ = buffer.sample(rng, 256, 1)
                    row["reward_expert"] = float(disc.reward(torch.from_numpy(eo[:, 0]), torch.from_numpy(eo[:, 1])).mean())
                    row["reward_agent"] = float(disc.reward(torch.from_numpy(ao[:, 0]), torch.from_numpy(ao[:, 1])).mean())
                run.history.append(row)
                acc = {}
                if on_progress is not None:
                    on_progress(run.step, cfg.steps, row.get("disc_loss", float("nan")),
                                {k: v for k, v in row.items() if isinstance(v, float)})
                bar.set_postfix(succ=f"{row['train_success']:.2f}", acc=f"{row.get('disc_accuracy', 0):.2f}",
                                r_e=f"{row['reward_expert']:.1f}", r_a=f"{row['reward_agent']:.1f}")
            if cfg.eval_episodes and run.step - last_eval >= cfg.eval_every:
                eval_now()
                last_eval = run.step
            if run.step - last_ckpt >= cfg.checkpoint_every:
                checkpoint()
                last_ckpt = run.step
    finally:
        bar.close()
        env.close()
    stopped = bool(should_stop and should_stop())
    if cfg.eval_episodes and not stopped and (not run.evals or run.evals[-1]["step"] != run.step):
        eval_now()
    checkpoint()
    record = {"config": configs, "meta": meta or {}, "step": run.step, "episodes": run.episodes,
              "seconds": round(run.seconds, 1), "evals": run.evals, "history": run.history,
              "skipped": dict(once.counts), "stopped": stopped}
    write_json_atomic(out / f"{name}.json", record)
    plot_curves(record, out / f"{name}_curves.png")
    return record


def plot_curves(record: dict, path: Path) -> None:
    """The PNG of a run: discriminator loss / accuracy, mean learned reward (expert vs agent), success against
    decisions and against wall clock, and (from each evaluation) the agent's Q against the returns that followed
    and the rank agreement of Q and of the learned reward with what they should predict."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hist = [h for h in record["history"] if "train_success" in h]
    evals = record["evals"]
    fig, ax = plt.subplots(2, 3, figsize=(16, 7.5))
    steps = [h["step"] for h in hist]
    if hist and "disc_loss" in hist[-1]:
        rows = [h for h in hist if "disc_loss" in h]
        ax[0, 0].plot([h["step"] for h in rows], [h["disc_loss"] for h in rows], label="BCE loss")
        ax[0, 0].plot([h["step"] for h in rows], [h["disc_accuracy"] for h in rows], label="accuracy")
    ax[0, 0].set(title="discriminator", xlabel="environment decisions (5 Hz)")
    if ax[0, 0].lines:  # nothing to label before the first discriminator update
        ax[0, 0].legend()
    ax[0, 1].plot(steps, [h.get("reward_expert", np.nan) for h in hist], label="expert transitions")
    ax[0, 1].plot(steps, [h.get("reward_agent", np.nan) for h in hist], label="agent transitions")
    ax[0, 1].set(title="mean learned reward log D - log(1 - D)", xlabel="environment decisions")
    ax[0, 1].legend()
    ax[1, 0].plot([e["step"] for e in evals], [100 * e["success"] for e in evals], "o-", label="evaluation seeds")
    ax[1, 0].plot([e["step"] for e in evals], [100 * e.get("prior_success", np.nan) for e in evals], "s--",
                  alpha=0.7, label="the prior alone (no planning)")
    ax[1, 0].plot(steps, [100 * h["train_success"] for h in hist], alpha=0.5, label="training episodes (explore)")
    ax[1, 0].set(title="true success (%)", xlabel="environment decisions", ylim=(-2, 102))
    ax[1, 0].legend()
    ax[1, 1].plot([e["seconds"] / 60 for e in evals], [100 * e["success"] for e in evals], "o-")
    ax[1, 1].set(title="true success (%) vs wall clock", xlabel="minutes (this machine)", ylim=(-2, 102))
    learned = [e for e in evals if "q_mean" in e]
    x = [e["step"] for e in learned]
    ax[0, 2].plot(x, [e["q_mean"] for e in learned], "o-", label="its Q(s_t, a_t)")
    ax[0, 2].plot(x, [e["return_mean"] for e in learned], "s-", label="the discounted return that followed")
    ax[0, 2].set(title="value: Q against what followed (latest 100 episodes)", xlabel="environment decisions")
    ax[1, 2].plot(x, [np.nan if e["q_spearman"] is None else e["q_spearman"] for e in learned], "o-",
                  label="Q vs the returns that followed")
    if any("reward_spearman" in e for e in learned):
        ax[1, 2].plot(x, [np.nan if e.get("reward_spearman") is None else e["reward_spearman"] for e in learned],
                      "s-", label="learned reward vs the dense reward")
    ax[1, 2].set(title="rank agreement (Spearman)", xlabel="environment decisions", ylim=(-1.05, 1.05))
    for a in (ax[0, 2], ax[1, 2]):
        if a.lines:
            a.legend()
    reward = record["config"]["airl"]["reward"]
    fig.suptitle(f"AIRL / TD-MPC, reward {reward}: {record['step']} decisions, {record['episodes']} episodes, "
                 f"{record['seconds'] / 60:.0f} min")
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(path)
