"""AIRL with TD-MPC (the paper's section 5): a reward learned by a transition discriminator, expert against agent,
optimised by a TD-MPC agent acting in the simulator (no rclpy).

Loop (`AirlTrainer.run`, or `train_airl` in one call; any environment with `reset(seed) -> obs`,
`step(a) -> (obs, StepInfo)`):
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
    from visirl_description.actions import ActionConfig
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


class AirlTrainer:
    """One training run (see the module docstring), its steps as methods: `run` is the loop of them.

    make_env() -> an environment (obs_dim, act_dim, reset(seed), step(a), close()); demos: demo_episodes(...)
    arrays; action_cfg: the ActionConfig as a dict (stored for the policy); meta: what the policy needs to
    rebuild its inputs (detector, image size), stored too; reward_fn(obs (B, H+1, D), dense (B, H)) -> (B, H)
    replaces the reward (tests; a NaN there is a skipped update). The constructor opens the training
    environment and checks the demonstrations against it (ValueError)."""

    def __init__(self, make_env: Callable, demos: dict[str, np.ndarray], out: str | Path, cfg: AirlConfig,
                 agent_cfg: TdmpcConfig, disc_cfg: DiscriminatorConfig, action_cfg: dict | None = None,
                 meta: dict | None = None, name: str = "airl", reward_fn: Callable | None = None,
                 log: Callable[[str], None] | None = None):
        from visirl_compute.configs import to_dict

        self.make_env, self.demos, self.cfg, self.disc_cfg = make_env, demos, cfg, disc_cfg
        self.horizon = agent_cfg.horizon  # of the world-model batches: this run's, not a resumed agent's
        self.meta, self.name, self.reward_fn = meta or {}, name, reward_fn
        self.log = log or (lambda text: print(f"note: {text}", file=sys.stderr))
        self.once = LogOnce(self.log, note="logged once; counted in the history as skipped_{kind}")
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.ckpt, self.buf_path = self.out / f"{name}.safetensors", self.out / f"{name}_buffer.safetensors"
        torch.set_num_threads(cfg.threads)
        self.env = make_env()
        self.obs_dim, self.act_dim = obs_dim, act_dim = self.env.obs_dim, self.env.act_dim
        self.validate()
        self.configs = {"airl": to_dict(cfg), "agent": to_dict(agent_cfg), "discriminator": to_dict(disc_cfg),
                        "actions": action_cfg or {}, "obs_dim": obs_dim, "act_dim": act_dim}
        self.rng = np.random.default_rng(cfg.seed)
        self.agent = TdmpcAgent(obs_dim, act_dim, agent_cfg, seed=cfg.seed)
        self.disc = Discriminator(obs_dim, disc_cfg)
        self.buffer = Buffer(cfg.buffer_episodes, cfg.episode_steps, obs_dim, act_dim)
        self.state = Run()
        self.demo_buf = Buffer(len(demos["obs"]), cfg.episode_steps, obs_dim, act_dim)
        for i in range(len(demos["obs"])):
            self.demo_buf.add(demos["obs"][i], demos["action"][i], demos["dense"][i])
        self.acc: dict[str, list] = {}  # the update metrics and episode outcomes since the last history row
        self.start = time.perf_counter()
        self.last_ckpt = self.last_eval = 0

    def validate(self) -> None:
        """The demonstrations fit the environment and the episode length: ValueError (the environment closed)."""
        d_obs, d_act, cfg = self.demos["obs"], self.demos["action"], self.cfg
        problem = None
        if d_obs.shape[2] != self.obs_dim or d_act.shape[2] != self.act_dim:
            problem = (f"demonstrations have {d_obs.shape[2]} observation features and {d_act.shape[2]} action "
                       f"dims, the environment {self.obs_dim} and {self.act_dim} (recorded with another keypoint "
                       "count or action space?)")
        elif d_obs.shape[1] != cfg.episode_steps + 1:
            problem = f"demonstration episodes have {d_obs.shape[1] - 1} steps, episode_steps is {cfg.episode_steps}"
        if problem:
            self.env.close()
            raise ValueError(problem)

    def elapsed(self) -> float:
        """Seconds of training over all runs."""
        return time.perf_counter() - self.start

    def budget_spent(self) -> bool:
        """The time budget (over all runs) or the decision budget is used up."""
        cfg = self.cfg
        return ((cfg.minutes > 0 and self.elapsed() >= cfg.minutes * 60)
                or (cfg.steps > 0 and self.state.step >= cfg.steps))

    def begin(self, resume: bool = True) -> None:
        """Resume from the checkpoint when asked and there is one, else pretrain; the clock counts on from the
        checkpoint's."""
        resumed = resume and self.resume()
        self.start = time.perf_counter() - self.state.seconds
        if not resumed:
            self.pretrain()
        self.last_ckpt = self.last_eval = self.state.step

    def resume(self) -> bool:
        """Restore the agent, discriminator, run state and RNG states from `<name>.safetensors` and the replay
        buffer beside it; False where there is no checkpoint. CheckpointError for another observation size."""
        from visirl_compute.checkpoint import CheckpointError, load_bundle

        if not self.ckpt.exists():
            return False
        self.agent, self.disc, _, old = load_airl(self.ckpt, restore_rng=True)
        if old["config"]["obs_dim"] != self.obs_dim or old["config"]["act_dim"] != self.act_dim:
            raise CheckpointError(f"{self.ckpt}: an agent of {old['config']['obs_dim']} observation features, this "
                                  f"run has {self.obs_dim} (another keypoint count?); --no-resume starts afresh")
        ex = old["extra"]
        st = self.state = Run(old["step"], ex["episodes"], ex["seconds"], ex["history"], ex["evals"],
                              ex.get("skipped", {}))
        self.once.counts.update(st.skipped)
        if self.buf_path.exists():
            bt, _ = load_bundle(self.buf_path, "airl_buffer")
            self.buffer.load({k[len("extra/"):]: v for k, v in bt.items() if k.startswith("extra/")})
            self.rng = np.random.default_rng(np.random.SeedSequence(self.cfg.seed, spawn_key=(st.step,)))
        self.log(f"resumed {self.ckpt} at decision {st.step} ({st.episodes} episodes, {st.seconds / 60:.1f} min)")
        return True

    def pretrain(self) -> None:
        """The prior behaviour-cloned on the demonstrations, the world model pre-fitted, the first evaluation."""
        cfg = self.cfg
        d_obs = torch.from_numpy(self.demos["obs"][:, :-1].reshape(-1, self.obs_dim))
        d_act = torch.from_numpy(self.demos["action"].reshape(-1, self.act_dim))
        bc_curve = self.agent.pretrain_prior(d_obs, d_act, cfg.pretrain_iterations, cfg.batch_size, self.rng)
        for _ in range(cfg.model_pretrain_iterations):
            self.model_update()
        self.state.history.append({"step": 0, "seconds": round(self.elapsed(), 1),
                                   "bc_loss": bc_curve[-1] if bc_curve else None})
        if cfg.eval_episodes:
            self.evaluate()

    def collect_episode(self) -> None:
        """One fixed-horizon episode on the next training scene, learning after every decision; it goes into
        the replay buffer (dropped, logged once, if not finite)."""
        st, cfg = self.state, self.cfg
        seed = cfg.train_seed + st.episodes
        o = self.env.reset(seed)
        self.agent.reset()
        ep_obs, ep_act, ep_dense, success = [o], [], [], False
        for _ in range(cfg.episode_steps):
            a = self.agent.prior_action(o) if st.step < cfg.seed_steps else self.agent.plan(o, explore=True)
            o, info = self.env.step(a)
            ep_obs.append(o)
            ep_act.append(a)
            ep_dense.append(info.dense)
            success |= info.success
            st.step += 1
            self.learn()
        ep = np.stack(ep_obs)
        if np.isfinite(ep).all() and np.isfinite(ep_act).all():
            self.buffer.add(ep, np.stack(ep_act), np.asarray(ep_dense))
        else:
            self.once("episode", f"dropped episode {st.episodes} (seed {seed}): non-finite observations")
        st.episodes += 1
        self.acc.setdefault("train_success", []).append(float(success))
        self.acc.setdefault("dense_return", []).append(float(np.sum(ep_dense)))

    def learn(self) -> None:
        """The updates after a decision: once the seed steps are done (catching up on them at that step), the
        world-model updates; every `disc_every` decisions a discriminator step."""
        step, cfg = self.state.step, self.cfg
        if step == cfg.seed_steps and self.buffer.size:
            for _ in range(cfg.seed_steps):
                self.model_update()
        if step >= cfg.seed_steps and self.buffer.size:
            for _ in range(cfg.updates_per_step):
                self._accumulate(self.model_update())
        if step % cfg.disc_every == 0:
            self._accumulate(self.disc_update())

    def _accumulate(self, info: dict | None) -> None:
        for k, v in (info or {}).items():
            self.acc.setdefault(k, []).append(v)

    def world_batch(self):
        """A batch of sub-trajectories, `demo_fraction` of them from the demonstrations (all of them before the
        first episode): obs, action, dense, is_demo."""
        cfg, H = self.cfg, self.horizon
        nd = int(round(cfg.batch_size * cfg.demo_fraction)) if self.buffer.size else cfg.batch_size
        parts = [self.demo_buf.sample(self.rng, nd, H)]
        if cfg.batch_size - nd:
            parts.append(self.buffer.sample(self.rng, cfg.batch_size - nd, H))
        o, a, d = (torch.from_numpy(np.concatenate(x)) for x in zip(*parts))
        is_demo = torch.zeros(cfg.batch_size, dtype=torch.bool)
        is_demo[:nd] = True
        return o, a, d, is_demo

    def model_update(self) -> dict | None:
        """One world-model update on the current reward; None (logged once) where it is not finite."""
        o, a, d, is_demo = self.world_batch()
        r = _batch_rewards(self.cfg.reward, self.disc, o, d, self.reward_fn)
        try:
            if not torch.isfinite(r).all():
                raise FloatingPointError("the reward returned NaN or inf")
            return self.agent.update(o, a, r, is_demo, a)
        except FloatingPointError as exc:
            self.once("update", f"skipped a world-model update: {exc}")
            return None

    def disc_update(self) -> dict | None:
        """One discriminator step, demonstration transitions against the agent's (none before the first
        episode); None (logged once) where it is not finite."""
        if not self.buffer.size:
            return None
        n = self.disc_cfg.batch_size
        eo, _, _ = self.demo_buf.sample(self.rng, n, 1)
        ao, _, _ = self.buffer.sample(self.rng, n, 1)
        eo, ao = torch.from_numpy(eo), torch.from_numpy(ao)
        try:
            return self.disc.update(eo[:, 0], eo[:, 1], ao[:, 0], ao[:, 1])
        except FloatingPointError as exc:
            self.once("disc", f"skipped a discriminator update: {exc}")
            return None

    def log_row(self) -> dict:
        """The history row of the episodes since the last one: the means of their metrics and the mean learned
        reward on expert and on agent transitions."""
        st = self.state
        row = {"step": st.step, "episodes": st.episodes, "seconds": round(self.elapsed(), 1),
               **{k: float(np.mean(v)) for k, v in self.acc.items()}}
        with torch.no_grad():
            eo, _, _ = self.demo_buf.sample(self.rng, 256, 1)
            ao, _, _ = self.buffer.sample(self.rng, 256, 1)
            eo, ao = torch.from_numpy(eo), torch.from_numpy(ao)
            row["reward_expert"] = float(self.disc.reward(eo[:, 0], eo[:, 1]).mean())
            row["reward_agent"] = float(self.disc.reward(ao[:, 0], ao[:, 1]).mean())
        st.history.append(row)
        self.acc = {}
        return row

    def evaluate(self) -> None:
        """The agent (no exploration) and its prior alone on the evaluation seeds, with the learned parts'
        diagnostics: an entry of `evals` and a log line."""
        cfg, st = self.cfg, self.state
        seeds = range(cfg.eval_seed, cfg.eval_seed + cfg.eval_episodes)
        t0 = time.perf_counter()
        res = evaluate_agent(self.make_env, self.agent, seeds, cfg.eval_steps)
        pri = evaluate_agent(self.make_env, self.agent, seeds, cfg.eval_steps, prior=True)
        learned = self.learned_parts()
        st.evals.append({"step": st.step, "episodes": st.episodes, "seconds": round(self.elapsed(), 1), **res,
                         "prior_success": pri["success"], **learned,
                         "eval_seconds": round(time.perf_counter() - t0, 1)})
        self.last_eval = st.step
        self.log(_eval_line(st, self.elapsed(), cfg, res, pri, learned))

    def learned_parts(self) -> dict:
        """The agent's Q against the returns that followed in its latest episodes, and the learned reward against
        the dense one (diagnostics.value_agreement / reward_agreement; they change no state, use no shared RNG)."""
        cfg = self.cfg
        if self.buffer.size < 5 or self.reward_fn is not None:  # too few episodes, or a reward it cannot recompute
            return {}
        from visirl_learning.diagnostics import reward_agreement, value_agreement

        recent = self.buffer.tensors(last=100)
        va = value_agreement(self.agent, self.disc, recent, cfg.reward, upto=min(20, cfg.episode_steps))
        out = {"q_mean": va["q_mean"], "return_mean": va["return_mean"], "q_spearman": va["spearman"],
               "q_relative_error": va["relative_error"], "q_perturbed_higher": va["perturbed_higher"]}
        if cfg.reward != "privileged":
            out["reward_spearman"] = reward_agreement(self.disc, recent)["spearman"]
        return out

    def checkpoint(self) -> None:
        """The checkpoint and the replay buffer beside it, atomically."""
        from visirl_compute.checkpoint import save_bundle

        st = self.state
        st.seconds = self.elapsed()
        st.skipped = dict(self.once.counts)
        save_airl(self.ckpt, self.agent, self.disc, st, self.configs, self.meta)
        save_bundle(self.buf_path, "airl_buffer", {}, {}, {}, st.step, extra_tensors=self.buffer.tensors())
        self.last_ckpt = st.step

    def finish(self, stopped: bool = False) -> dict:
        """The last evaluation (unless stopped, or one was just made), the checkpoint, the record
        (`<name>.json`, returned) and its curves (`<name>_curves.png`)."""
        from visirl_compute.files import write_json_atomic

        st = self.state
        if self.cfg.eval_episodes and not stopped and (not st.evals or st.evals[-1]["step"] != st.step):
            self.evaluate()
        self.checkpoint()
        record = {"config": self.configs, "meta": self.meta, "step": st.step, "episodes": st.episodes,
                  "seconds": round(st.seconds, 1), "evals": st.evals, "history": st.history,
                  "skipped": dict(self.once.counts), "stopped": stopped}
        write_json_atomic(self.out / f"{self.name}.json", record)
        plot_curves(record, self.out / f"{self.name}_curves.png")
        return record

    def run(self, *, resume: bool = True, should_stop: Callable[[], bool] | None = None,
            on_progress: Callable | None = None, progress: bool = True) -> dict:
        """Train until the budget is spent or should_stop() (checked after every episode; the run then
        checkpoints and returns, a restart resumes); returns the record. on_progress(step, total, loss, metrics)
        after every history row; progress: a progress bar."""
        from tqdm import tqdm

        stop = should_stop or (lambda: False)
        cfg = self.cfg
        try:
            self.begin(resume)
            with tqdm(total=cfg.steps or None, initial=self.state.step, desc=f"airl ({cfg.reward})", unit="dec",
                      disable=not progress, dynamic_ncols=True) as bar:
                while not self.budget_spent() and not stop():
                    self.collect_episode()
                    bar.update(cfg.episode_steps)
                    if self.state.episodes % 5 == 0:
                        _show_row(self.log_row(), cfg.steps, bar, on_progress)
                    if cfg.eval_episodes and self.state.step - self.last_eval >= cfg.eval_every:
                        self.evaluate()
                    if self.state.step - self.last_ckpt >= cfg.checkpoint_every:
                        self.checkpoint()
        finally:
            self.env.close()
        return self.finish(stopped=bool(stop()))


def _show_row(row: dict, total: int, bar, on_progress: Callable | None) -> None:
    """A history row to the on_progress callback and the progress bar."""
    if on_progress is not None:
        on_progress(row["step"], total, row.get("disc_loss", float("nan")),
                    {k: v for k, v in row.items() if isinstance(v, float)})
    bar.set_postfix(succ=f"{row['train_success']:.2f}", acc=f"{row.get('disc_accuracy', 0):.2f}",
                    r_e=f"{row['reward_expert']:.1f}", r_a=f"{row['reward_agent']:.1f}")


def _eval_line(st: Run, seconds: float, cfg: AirlConfig, res: dict, pri: dict, learned: dict) -> str:
    """The log line of an evaluation."""
    q = (f"; Q {learned['q_mean']:.1f} against the returns that followed {learned['return_mean']:.1f} "
         f"(Spearman {learned['q_spearman'] if learned['q_spearman'] is not None else '-'})"
         if "q_mean" in learned else "")
    return (f"decision {st.step} ({st.episodes} episodes, {seconds / 60:.1f} min): success "
            f"{res['successes']}/{res['episodes']} on seeds {cfg.eval_seed}-{cfg.eval_seed + cfg.eval_episodes - 1}, "
            f"(the prior alone {pri['successes']}/{pri['episodes']}), plan p95 {res['plan_ms_p95']:.0f} ms{q}")


def train_airl(make_env: Callable, demos: dict[str, np.ndarray], out: str | Path, cfg: AirlConfig,
               agent_cfg: TdmpcConfig, disc_cfg: DiscriminatorConfig, action_cfg: dict | None = None,
               meta: dict | None = None, resume: bool = True, progress: bool = True,
               reward_fn: Callable | None = None, log: Callable[[str], None] | None = None,
               name: str = "airl", on_progress: Callable | None = None,
               should_stop: Callable[[], bool] | None = None) -> dict:
    """Train (or resume) an AIRL / TD-MPC agent; returns the final record. Writes `<out>/<name>.safetensors`
    (the agent), `<name>_buffer.safetensors`, `<name>.json` (the record) and `<name>_curves.png`. The arguments
    are AirlTrainer's and AirlTrainer.run's."""
    trainer = AirlTrainer(make_env, demos, out, cfg, agent_cfg, disc_cfg, action_cfg, meta, name=name,
                          reward_fn=reward_fn, log=log)
    return trainer.run(resume=resume, should_stop=should_stop, on_progress=on_progress, progress=progress)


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
