"""AIRL with TD-MPC on small, fast cases: the TD target, the reward's definition, MPPI on known dynamics, a tiny
adversarial run on a 2-D point task, checkpoints and resume, bad input."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from torch import nn

from visirl_learning.agent_env import StepInfo
from visirl_learning.airl import AirlConfig, evaluate_agent, load_airl, train_airl
from visirl_learning.discriminator import Discriminator, DiscriminatorConfig
from visirl_learning.tdmpc import TdmpcAgent, TdmpcConfig, td_target
from visirl_compute.checkpoint import CheckpointError

GOAL = np.array([0.5, 0.5])


class PointEnv:
    """A 2-D point that must reach GOAL: obs = position, action = a step of 0.1 x a; dense = -distance."""

    obs_dim = 2
    act_dim = 2

    def reset(self, seed: int) -> np.ndarray:
        self.x = np.random.default_rng(seed).uniform(-0.5, 0.5, 2)
        return self.x.astype(np.float32)

    def step(self, a):
        self.x = np.clip(self.x + 0.1 * np.clip(a, -1, 1), -1, 1)
        d = float(np.linalg.norm(self.x - GOAL))
        return self.x.astype(np.float32), StepInfo(d < 0.1, False, -d)

    def close(self) -> None:
        pass


def point_demos(n: int, steps: int) -> dict[str, np.ndarray]:
    env, obs, act, dense = PointEnv(), [], [], []
    for i in range(n):
        o = [env.reset(1000 + i)]
        a, d = [], []
        for _ in range(steps):
            u = np.clip((GOAL - env.x) / 0.1, -1, 1)
            x, info = env.step(u)
            o.append(x)
            a.append(u)
            d.append(info.dense)
        obs.append(o)
        act.append(a)
        dense.append(d)
    return {"obs": np.asarray(obs, np.float32), "action": np.asarray(act, np.float32),
            "dense": np.asarray(dense, np.float32)}


TINY_AGENT = TdmpcConfig(latent_dim=16, enc_dim=32, mlp_dim=64, num_samples=64, num_pi_trajs=8, num_elites=16,
                         iterations=3, bc_coef=0.0, q_warmup=0, plan_gate=False)  # the loop itself


def tiny_cfg(**kw) -> AirlConfig:
    base = dict(minutes=0, steps=300, episode_steps=15, seed_steps=60, pretrain_iterations=0,
                model_pretrain_iterations=0, batch_size=64, eval_every=10**6, eval_episodes=8, eval_steps=15,
                checkpoint_every=10**6, disc_every=1)
    return AirlConfig(**{**base, **kw})


def test_td_target_on_a_hand_made_batch():
    r = torch.tensor([[1.0, 2.0], [0.0, -1.0]])
    v = torch.tensor([[10.0, 20.0], [5.0, 0.0]])
    assert torch.allclose(td_target(r, v, 0.9), torch.tensor([[10.0, 20.0], [4.5, -1.0]]))
    # inside an update: online Q heads start at 0 and the target heads are set to a constant c, so the value
    # loss is sum_t rho^t (r_t + gamma c)^2 exactly
    cfg = TdmpcConfig(latent_dim=8, enc_dim=16, mlp_dim=16, horizon=2, discount=0.9, rho=0.5)
    agent = TdmpcAgent(3, 2, cfg)
    for q in agent.model.target_qs:
        nn.init.zeros_(q[-1].weight)
        nn.init.constant_(q[-1].bias, 4.0)
    obs, act = torch.randn(5, 3, 3), torch.rand(5, 2, 2) * 2 - 1
    reward = torch.tensor([1.0, 3.0]).expand(5, 2)
    out = agent.update(obs, act, reward)
    expected = (1.0 + 0.9 * 4.0) ** 2 + 0.5 * (3.0 + 0.9 * 4.0) ** 2
    assert out["value_loss"] == pytest.approx(expected, rel=1e-5)


@pytest.mark.parametrize("form", ["shaped", "gail"])
def test_reward_is_log_d_minus_log_one_minus_d(form):
    torch.manual_seed(0)
    disc = Discriminator(4, DiscriminatorConfig(form=form, reward_clip=50.0, discount=0.9))
    s, s2 = torch.randn(64, 4), torch.randn(64, 4)
    d = torch.sigmoid(disc.logit(s, s2)).double()
    assert torch.allclose(disc.reward(s, s2).double(), torch.log(d) - torch.log(1 - d), atol=1e-5)
    if form == "shaped":  # f = g(s) + gamma h(s') - h(s)
        f = disc.g(s) + 0.9 * disc.h(s2) - disc.h(s)
        assert torch.allclose(disc.logit(s, s2), f.squeeze(-1), atol=1e-6)
    clipped = Discriminator(4, DiscriminatorConfig(form=form, reward_clip=0.01))
    assert clipped.reward(s, s2).abs().max() <= 0.01 + 1e-7


def test_mppi_improves_a_known_cost_on_toy_dynamics():
    """Hand-set world model: z' = z + 0.1 a, r = -|z' - goal|^2, no value: MPPI must beat random actions and
    improve with iterations."""
    goal = torch.tensor([0.05, -0.03])  # one step of a = (0.5, -0.3) reaches it

    def planner(iterations: int) -> TdmpcAgent:
        return _toy_agent(goal, torch.zeros(2), iterations=iterations, plan_gate=False)

    z0 = np.array([0.0, 0.0])

    def cost(a):
        return float(((torch.as_tensor(z0) + 0.1 * torch.as_tensor(a) - goal.double()) ** 2).sum())

    rand = np.mean([cost(a) for a in np.random.default_rng(0).uniform(-1, 1, (500, 2))])
    one = np.mean([cost(planner(1).plan(z0)) for _ in range(5)])
    six = np.mean([cost(planner(6).plan(z0)) for _ in range(5)])
    best = cost(np.clip((goal.numpy() - z0) / 0.1, -1, 1))
    assert six < one < rand
    assert six - best < 0.05 * (rand - best)


def _toy_agent(goal: torch.Tensor, prior_mean: torch.Tensor, **cfg) -> TdmpcAgent:
    """A hand-set world model: z' = z + 0.1 a, r = -|z' - goal|^2, no value, a prior whose mean is a fixed
    action; `cfg`: TdmpcConfig fields over the toy planner's."""
    base = dict(latent_dim=8, enc_dim=8, mlp_dim=8, num_samples=256, num_pi_trajs=0, num_elites=32, iterations=6,
                horizon=3, temperature=20.0)
    agent = TdmpcAgent(2, 2, TdmpcConfig(**{**base, **cfg}), seed=0)
    m = agent.model
    m.encoder = nn.Identity()
    m.next = lambda z, a: z + 0.1 * a
    m.r = lambda z, a: -((z + 0.1 * a - goal) ** 2).sum(-1)
    m.q_all = lambda z, a, target=False: torch.zeros(1, *z.shape[:-1])
    m.policy = lambda z, sample=True, generator=None: (prior_mean.expand(*z.shape[:-1], 2),) * 3
    return agent


def _toy_gated(q_warmup: int, margin: float, gate: bool = True) -> TdmpcAgent:
    """The toy world of the MPPI test with a prior whose mean is a poor action."""
    return _toy_agent(torch.tensor([0.05, -0.03]), torch.tensor([-0.5, 0.5]), q_warmup=q_warmup,
                      plan_margin=margin, plan_gate=gate)


def test_the_plan_acts_only_after_the_warm_up_and_where_it_beats_the_prior():
    z0 = np.zeros(2)
    warm = _toy_gated(q_warmup=100, margin=0.0)
    assert warm.q_weight == 0.0
    warm.estimate_value = lambda *_a: pytest.fail("MPPI ran although the gate cannot trust its plan")
    np.testing.assert_allclose(warm.plan(z0), [-0.5, 0.5])  # in the warm-up: the prior's mean, no planning
    assert warm.acted == {"plan": 0, "prior": 1} and warm.last_acted == "prior"
    del warm.estimate_value
    warm.updates = 100  # the warm-up over: the plan (near the goal) beats the poor prior
    assert warm.q_weight == 1.0
    a = warm.plan(z0)
    assert warm.last_acted == "plan" and np.linalg.norm(a - [0.5, -0.3]) < 0.2
    strict = _toy_gated(q_warmup=0, margin=10.0)  # a margin the plan cannot beat: the prior acts
    np.testing.assert_allclose(strict.plan(z0), [-0.5, 0.5])
    assert strict.last_acted == "prior"
    ungated = _toy_gated(q_warmup=100, margin=10.0, gate=False)  # TD-MPC's planner: always the plan
    ungated.plan(z0)
    assert ungated.acted == {"plan": 1, "prior": 0}
    with pytest.raises(ValueError, match="plan_margin"):
        TdmpcConfig(plan_margin=-1.0)


def test_a_trained_agent_can_plan_with_other_planner_settings_and_only_those():
    from visirl_learning.tdmpc import PLANNER_FIELDS, with_planner

    cfg = TdmpcConfig(latent_dim=8, enc_dim=8, mlp_dim=8)
    other = with_planner(cfg, {"horizon": 1, "max_std": 0.5, "num_samples": 64})
    assert (other.horizon, other.max_std, other.num_samples, other.latent_dim) == (1, 0.5, 64, 8)
    assert set(PLANNER_FIELDS) <= {f.name for f in dataclasses.fields(TdmpcConfig)}
    with pytest.raises(ValueError, match="latent_dim are not planner settings"):
        with_planner(cfg, {"latent_dim": 16})  # the networks' sizes are fixed by the checkpoint
    with pytest.raises(ValueError, match="num_pi_trajs < num_samples"):
        with_planner(cfg, {"num_samples": 8})  # validated as any TdmpcConfig
    agent = TdmpcAgent(3, 2, cfg, seed=0)
    agent.cfg = with_planner(cfg, {"horizon": 1, "num_samples": 32, "num_pi_trajs": 4, "num_elites": 8})
    assert agent.plan(np.zeros(3)).shape == (2,)


@pytest.mark.slow
def test_tiny_airl_separates_expert_from_random_and_return_rises(tmp_path):
    demos = point_demos(20, 15)
    rec = train_airl(PointEnv, demos, tmp_path, tiny_cfg(steps=900, eval_every=450), TINY_AGENT,
                     DiscriminatorConfig(hidden=32, batch_size=64, grad_penalty=0.1, lr=1e-3), meta={},
                     progress=False, log=lambda _t: None)
    agent, disc, _, _ = load_airl(tmp_path / "airl.safetensors")
    rng = np.random.default_rng(1)
    s = torch.from_numpy(rng.uniform(-1, 1, (500, 2)).astype(np.float32))
    s2 = (s + 0.1 * torch.from_numpy(rng.uniform(-1, 1, (500, 2)).astype(np.float32))).clamp(-1, 1)
    e = torch.from_numpy(demos["obs"])
    expert_r = disc.reward(e[:, :-1].reshape(-1, 2), e[:, 1:].reshape(-1, 2)).mean()
    random_r = disc.reward(s, s2).mean()
    assert expert_r > random_r + 0.2
    returns = [ev["dense_return"] for ev in rec["evals"]]  # -(sum of distances to the goal) over 15 steps
    assert len(returns) == 3 and returns[-1] > returns[0] + 4.0, returns
    # Each evaluation after the first episodes logs Q against the returns that followed and the reward's ranks.
    assert "q_mean" not in rec["evals"][0]  # before any episode: nothing to compare with
    last = rec["evals"][-1]
    assert {"q_mean", "return_mean", "q_spearman", "q_relative_error", "reward_spearman"} <= set(last)
    assert last["reward_spearman"] > 0.3  # the learned reward ranks transitions by closeness to the goal
    assert (tmp_path / "airl_curves.png").stat().st_size > 10_000


def test_the_replay_buffer_hands_out_its_episodes_oldest_first_after_wrapping():
    from visirl_learning.airl import Buffer

    b = Buffer(3, 1, 1, 1)
    for i in range(5):  # 0 and 1 are overwritten by 3 and 4
        b.add(np.full((2, 1), i), np.full((1, 1), i), np.full(1, i))
    assert b.tensors()["dense"][:, 0].tolist() == [2, 3, 4]
    assert b.tensors(last=2)["obs"][:, 0, 0].tolist() == [3, 4]
    again = Buffer(3, 1, 1, 1)
    again.load(b.tensors())
    again.add(np.full((2, 1), 5), np.full((1, 1), 5), np.full(1, 5))  # a resumed run overwrites the oldest
    assert again.tensors()["dense"][:, 0].tolist() == [3, 4, 5]


@pytest.mark.slow
def test_checkpoint_round_trip_resume_and_determinism(tmp_path):
    demos = point_demos(6, 15)
    disc_cfg = DiscriminatorConfig(hidden=16, batch_size=32)
    a = train_airl(PointEnv, demos, tmp_path / "a", tiny_cfg(steps=150, eval_episodes=2), TINY_AGENT, disc_cfg, meta={"x": 1},
                   progress=False, log=lambda _t: None)
    b = train_airl(PointEnv, demos, tmp_path / "b", tiny_cfg(steps=150, eval_episodes=2), TINY_AGENT, disc_cfg, meta={"x": 1},
                   progress=False, log=lambda _t: None)
    def same(rec):  # same seed, same result (timings aside)
        return [(e["step"], e["successes"], e["dense_return"]) for e in rec["evals"]]

    assert same(a) == same(b)
    agent, disc, actions, meta = load_airl(tmp_path / "a" / "airl.safetensors")
    again, _, _, _ = load_airl(tmp_path / "a" / "airl.safetensors")
    obs = np.array([0.1, -0.2], dtype=np.float32)
    assert np.array_equal(agent.plan(obs), again.plan(obs))  # the planner's RNG state is in the checkpoint
    assert meta["extra"]["x"] == 1 and meta["step"] == 150
    assert agent.updates == meta["extra"]["pi_updates"] > 0  # the Q warm-up's count survives a resume
    logs: list[str] = []
    c = train_airl(PointEnv, demos, tmp_path / "a", tiny_cfg(steps=240, eval_episodes=2), TINY_AGENT, disc_cfg, meta={"x": 1},
                   progress=False, log=logs.append)
    assert any("resumed" in t for t in logs)
    assert c["step"] == 240 and c["episodes"] == 16
    assert len(c["history"]) > len(a["history"])


@pytest.mark.slow
def test_the_trainer_stops_after_an_episode_when_asked_and_reports_each_history_row(tmp_path):
    from visirl_learning.airl import AirlTrainer

    demos, disc_cfg, rows = point_demos(6, 15), DiscriminatorConfig(hidden=16, batch_size=32), []
    trainer = AirlTrainer(PointEnv, demos, tmp_path, tiny_cfg(steps=150, eval_episodes=2), TINY_AGENT, disc_cfg,
                          log=lambda _t: None)
    rec = trainer.run(should_stop=lambda: bool(rows), on_progress=lambda *row: rows.append(row), progress=False)
    assert rec["stopped"] and (rec["step"], rec["episodes"]) == (75, 5)  # a row every 5 episodes
    step, total, loss, metrics = rows[0]
    assert (step, total) == (75, 150) and loss == metrics["disc_loss"] and "reward_expert" in metrics
    assert [e["step"] for e in rec["evals"]] == [0]  # stopped: no last evaluation
    again = train_airl(PointEnv, demos, tmp_path, tiny_cfg(steps=150, eval_episodes=2), TINY_AGENT, disc_cfg,
                       progress=False, log=lambda _t: None)
    assert again["step"] == 150 and not again["stopped"] and [e["step"] for e in again["evals"]] == [0, 150]


def test_bad_input_is_an_error_or_a_skipped_update(tmp_path):
    demos = point_demos(4, 15)
    # demos of another size (another keypoint count): one-line ValueError
    wrong = {**demos, "obs": np.zeros((4, 16, 5), np.float32)}
    with pytest.raises(ValueError, match="observation features"):
        train_airl(PointEnv, wrong, tmp_path / "w", tiny_cfg(), TINY_AGENT, DiscriminatorConfig(), progress=False)
    # a corrupt checkpoint: CheckpointError naming the file
    bad = tmp_path / "airl.safetensors"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="airl.safetensors"):
        load_airl(bad)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_airl(tmp_path / "missing.safetensors")
    # a reward that returns NaN: the updates are skipped and counted, nothing is poisoned
    logs: list[str] = []
    rec = train_airl(PointEnv, demos, tmp_path / "nan", tiny_cfg(steps=90, eval_episodes=0), TINY_AGENT,
                     DiscriminatorConfig(), progress=False, log=logs.append,
                     reward_fn=lambda obs, dense: torch.full(dense.shape, float("nan")))
    assert rec["skipped"]["update"] > 0
    assert sum("skipped a world-model update" in t for t in logs) == 1  # logged once
    agent, _, _, _ = load_airl(tmp_path / "nan" / "airl.safetensors")
    assert all(torch.isfinite(p).all() for p in agent.model.parameters())
    # resuming a checkpoint of another observation size: one line naming the file
    other = point_demos(4, 15)

    class Wide(PointEnv):
        obs_dim = 3

        def reset(self, seed):
            return np.append(super().reset(seed), 0.0).astype(np.float32)

        def step(self, a):
            o, info = super().step(a)
            return np.append(o, 0.0).astype(np.float32), info

    wide = {**other, "obs": np.concatenate([other["obs"], np.zeros((4, 16, 1), np.float32)], axis=2)}
    with pytest.raises(CheckpointError, match="observation features"):
        train_airl(Wide, wide, tmp_path / "nan", tiny_cfg(steps=120), TINY_AGENT, DiscriminatorConfig(),
                   progress=False, log=lambda _t: None)


def test_configs_are_validated():
    with pytest.raises(ValueError):
        AirlConfig(reward="sparse")
    with pytest.raises(ValueError):
        AirlConfig(minutes=0, steps=0)
    with pytest.raises(ValueError):
        TdmpcConfig(latent_dim=10, simnorm_dim=8)
    with pytest.raises(ValueError):
        DiscriminatorConfig(form="wgan")
    assert dataclasses.asdict(AirlConfig())["reward"] == "airl"


def test_evaluate_agent_counts_successes():
    class Straight:
        def reset(self):
            pass

        def plan(self, obs, explore=False):
            return np.clip((GOAL - obs) / 0.1, -1, 1)

    res = evaluate_agent(PointEnv, Straight(), range(5), 15)
    assert res["successes"] == 5 and res["success"] == 1.0


def test_the_pessimistic_planner_values_a_sequence_by_the_smallest_q():
    """plan_q=min: the last latent is valued by the ensemble's min, mean otherwise; anything else is refused."""
    agent = TdmpcAgent(2, 2, TdmpcConfig(latent_dim=8, enc_dim=8, mlp_dim=8, q_warmup=10), seed=0)
    agent.updates = 10  # past the Q warm-up (until then the values at the end weigh less: below)
    m = agent.model
    m.encoder = nn.Identity()
    m.next = lambda z, a: z
    m.r = lambda z, a: torch.zeros(z.shape[0])
    m.q_all = lambda z, a, target=False: torch.stack([z[:, 0], z[:, 0] + 2 * z[:, 1]])  # disagree by 2 z_1
    m.policy = lambda z, sample=True, generator=None: (torch.zeros(*z.shape[:-1], 2),) * 3
    z = torch.tensor([[1.0, 0.0], [1.0, 1.0], [1.0, -1.0]])
    actions = torch.zeros(2, 3, 2)
    g2 = agent.cfg.discount ** 2
    assert torch.allclose(agent.estimate_value(z, actions), g2 * torch.tensor([1.0, 2.0, 0.0]))
    agent.cfg = dataclasses.replace(agent.cfg, plan_q="min")
    assert torch.allclose(agent.estimate_value(z, actions), g2 * torch.tensor([1.0, 1.0, -1.0]))
    agent.updates = 5  # half-way through the warm-up: the planner weighs Q as the prior's loss does
    assert torch.allclose(agent.estimate_value(z, actions), 0.5 * g2 * torch.tensor([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="plan_q is mean or min"):
        TdmpcConfig(plan_q="max")


def test_value_agreement_compares_q_with_the_discounted_returns_that_followed():
    """On an untrained agent (Q heads start at 0) and a hand-made buffer with the privileged reward: the returns
    are the rewards discounted to the episode's end, Q is 0 everywhere, and noise on the actions changes nothing."""
    from visirl_learning.diagnostics import value_agreement

    agent = TdmpcAgent(3, 2, TdmpcConfig(latent_dim=8, enc_dim=8, mlp_dim=8, discount=0.5), seed=0)
    N, T = 4, 3
    dense = torch.tensor([[1.0, 0.0, 2.0]] * 2 + [[0.0, 0.0, 5.0]] * 2)  # the last two reach the target
    buf = {"obs": torch.randn(N, T + 1, 3), "action": torch.zeros(N, T, 2), "dense": dense}
    va = value_agreement(agent, None, buf, "privileged", upto=2)
    # returns at t = 0, 1: 1 + 0.5 * 0 + 0.25 * 2 = 1.5, 0 + 0.5 * 2 = 1; and 1.25, 2.5
    assert va["return_mean"] == pytest.approx((1.5 + 1.0 + 1.25 + 2.5) / 4, abs=1e-3)  # rounded to 3 places
    assert (va["q_mean"], va["perturbed_gain"], va["perturbed_higher"]) == (0.0, 0.0, 0.0)
    assert va["relative_error"] == pytest.approx(np.mean([1.5, 1.0, 1.25, 2.5]) / np.std([1.5, 1.0, 1.25, 2.5]),
                                                 abs=1e-3)
    assert (va["episodes"], va["decisions"], va["on_target_episodes"]) == (4, 2, 2)
    assert va["spearman"] is None  # a constant Q ranks nothing


def test_agent_rewards_are_standardised_and_clipped():
    torch.manual_seed(0)
    disc = Discriminator(3, DiscriminatorConfig(reward_clip=3.0))
    s, s2 = torch.randn(512, 3) * 5, torch.randn(512, 3) * 5
    with torch.no_grad():
        disc.g[-1].weight.mul_(40)  # logits on a large scale
    for _ in range(1000):
        r = disc.agent_reward(s, s2)
    raw = disc.logit(s, s2)  # = log D - log(1 - D) before the clip
    assert r.std() == pytest.approx(1.0, abs=0.25) and abs(float(r.mean())) < 0.25
    assert r.abs().max() <= 3.0 and raw.std() > 3 * r.std()
    stats = (disc.r_mean.clone(), disc.r_var.clone())
    assert torch.equal(disc.agent_reward(s * 2, s2, update_stats=False), disc.agent_reward(s * 2, s2, update_stats=False))
    assert torch.equal(disc.r_mean, stats[0]) and torch.equal(disc.r_var, stats[1])  # a diagnostic leaves them


def _synthetic_demo_seqs(n: int = 8, k: int = 4, seed: int = 0):
    """Demonstrations whose keypoint 2 sits at a linear image of where the hand grasps (forward kinematics at the
    step the fingers begin to close); the other keypoints are noise."""
    from visirl_dynamics.data import Sequence
    from visirl_description.actions import ActionSpace
    from visirl_description.panda import REST_POSE

    actions, rng, seqs = ActionSpace(), np.random.default_rng(seed), []
    for i in range(n):
        q = np.tile(np.asarray(REST_POSE, dtype=np.float64)[:9], (12, 1))
        q[:, :7] += rng.normal(0, 0.15, 7)
        q[:, 7:9] = 0.04
        q[5:, 7:9] = 0.02  # closing from step 5: the grasp
        q[9:, 7:9] = 0.04  # opening at step 9: the release
        xy = actions.grasp_position(q[5])[:2]
        z = rng.uniform(0, 64, (12, k, 3)).astype(np.float32)
        z[:, 2, :2] = [20 + 60 * (xy[0] - 0.3), 32 + 60 * xy[1]]
        seqs.append(Sequence(f"demo_{i}", z, q, q[:, :8].copy(), np.zeros((12, 3)), np.zeros((12, 3)), seed=i))
    return seqs, actions


def test_the_cube_locator_finds_the_keypoint_that_predicts_the_grasp():
    from visirl_learning.agent_env import Observer, ObservationConfig, fit_locator_from_demos

    seqs, actions = _synthetic_demo_seqs()
    loc = fit_locator_from_demos(seqs + seqs[:3], actions, 64)  # repeated scenes (six cuts) count once
    assert loc["k"] == 2 and loc["scenes"] == 8 and loc["loo_m"] < 0.01  # m
    obs = Observer(4, 64, 1, actions, ObservationConfig(keypoints=True, joints=True, mirror=False, cube=True, clock=True), loc)
    for s in seqs[:3]:
        grasp = actions.grasp_position(s.q[5])
        np.testing.assert_allclose(obs.locate(s.z[0]), grasp[:2], atol=3e-3)
        obs.start(s.z[0])
        f = obs.features(s.z[5], s.q[5], s.q[4], t=5)
        assert f.shape == (obs.dim,) == (3 * 4 + 19 + 12 + 1,) and f.dtype == np.float32
        # the hand minus the cube seen first, at the grasp: (0, 0, its height above the demos' mean grasp)
        np.testing.assert_allclose(f[3 * 4 + 23: 3 * 4 + 25], 0.0, atol=0.015)  # x 5
        assert f[-1] == pytest.approx(5 / 50)
    assert obs.features(seqs[0].z[0], seqs[0].q[0], seqs[0].q[0], t=80)[-1] == 1.0  # the clock stops at 1
    with pytest.raises(ValueError, match="keypoints of shape"):
        obs.features(seqs[0].z[0, :3], seqs[0].q[0], seqs[0].q[0])
    with pytest.raises(ValueError, match="locator"):
        Observer(4, 64, 1, actions, ObservationConfig(cube=True))
    with pytest.raises(ValueError, match="locator"):  # the default features are relative to the located cube
        Observer(4, 64, 1, actions, ObservationConfig())


def test_the_raw_keypoints_of_side_by_side_views_span_the_unit_box():
    """Two views side by side (K counts both): x runs over both images' width, y over one's height."""
    from visirl_description.actions import ActionSpace
    from visirl_learning.agent_env import Observer, ObservationConfig
    from visirl_description.panda import REST_POSE

    obs = Observer(4, 64, 2, ActionSpace(), ObservationConfig(keypoints=True, joints=True, mirror=False, cube=False))
    z = np.array([[0.0, 0.0, 0.5], [64.0, 32.0, 1.0], [128.0, 64.0, 0.0], [96.0, 16.0, 0.2]])
    q = np.asarray(REST_POSE, dtype=np.float64)
    kp = obs.features(z, q, q)[:12].reshape(4, 3)
    np.testing.assert_allclose(kp, [[-1, -1, 0.5], [0, 0, 1.0], [1, 1, 0.0], [0.5, -0.5, 0.2]], atol=1e-6)


def test_the_observer_round_trips_through_checkpoint_metadata_and_demo_episodes_keep_the_clock():
    from visirl_learning.agent_env import (BASIC, Observer, ObservationConfig, demo_episodes, feature_dim,
                                           fit_locator_from_demos, motion_slice, observer_from_meta)
    from visirl_sim.config import SimConfig

    seqs, actions = _synthetic_demo_seqs()
    obs = Observer(4, 64, 1, actions, ObservationConfig(keypoints=True, joints=True, mirror=False, cube=True, clock=True, episode_steps=20),
                   fit_locator_from_demos(seqs, actions, 64))
    again = observer_from_meta({"observer": obs.to_meta()}, actions, 4, 64, 1)
    for o in (obs, again):
        o.start(seqs[1].z[0])
    np.testing.assert_array_equal(obs.features(seqs[1].z[3], seqs[1].q[3], seqs[1].q[2], 3),
                                  again.features(seqs[1].z[3], seqs[1].q[3], seqs[1].q[2], 3))
    old = observer_from_meta({}, actions, 4, 64, 1)  # a checkpoint from before the observer: the basic features
    assert old.cfg == BASIC and old.dim == feature_dim(4) == 3 * 4 + 19
    s19 = {"observer": {"config": {"cube": True, "clock": False, "episode_steps": 50}, "locator": obs.locator}}
    then = observer_from_meta(s19, actions, 4, 64, 1)  # an older checkpoint: its fields named, the rest as then
    assert then.cfg.keypoints and then.cfg.joints and then.cfg.absolute and not then.cfg.mirror
    assert then.dim == 3 * 4 + 19 + 12
    eps = demo_episodes(seqs[:2], actions, obs, 20, SimConfig())
    assert eps["obs"].shape == (2, 21, obs.dim) and eps["action"].shape == (2, 20, 5)
    np.testing.assert_allclose(eps["obs"][0, :, -1], np.minimum(np.arange(21) / 20, 1.0), atol=1e-6)
    np.testing.assert_array_equal(eps["obs"][0, 12:, 3 * 4 + 9: 3 * 4 + 16], 0.0)  # held: no motion
    assert motion_slice(4, BASIC) == slice(3 * 4 + 9, 3 * 4 + 16)


def test_the_relative_features_leave_out_keypoints_and_joints_and_do_not_depend_on_them():
    from visirl_learning.agent_env import (Observer, ObservationConfig, demo_episodes, feature_dim,
                                           fit_locator_from_demos, motion_slice)
    from visirl_sim.config import SimConfig

    seqs, actions = _synthetic_demo_seqs()
    cfg = ObservationConfig(keypoints=False, joints=False, cube=True)
    obs = Observer(4, 64, 1, actions, cfg, fit_locator_from_demos(seqs, actions, 64))
    assert obs.dim == feature_dim(4, cfg) == 2 + 3 + 3 + 12
    s = seqs[1]
    obs.start(s.z[0])
    q = s.q[3].copy()
    q[:7] += 0.05  # the arm moved since the last decision
    f = obs.features(s.z[3], q, s.q[2], 3)
    # the hand's step since one decision ago, from forward kinematics (x 25), where the joint motion was
    step = (actions.grasp_position(q) - actions.grasp_position(s.q[2])) * 25
    assert np.abs(step).max() > 0.1
    np.testing.assert_allclose(f[motion_slice(4, cfg)], step, rtol=1e-5, atol=1e-5)
    # keypoints other than the located one do not enter
    z = s.z[3].copy()
    z[[i for i in range(4) if i != obs.loc_k], :2] += 7.0
    np.testing.assert_array_equal(obs.features(z, q, s.q[2], 3), f)
    eps = demo_episodes(seqs[:2], actions, obs, 20, SimConfig())
    np.testing.assert_array_equal(eps["obs"][0, 12:, motion_slice(4, cfg)], 0.0)  # held: no motion
    with pytest.raises(ValueError, match="cube=false needs keypoints=true"):
        ObservationConfig(keypoints=False, cube=False)
    with pytest.raises(ValueError, match="cube=false needs keypoints=true"):  # the defaults leave the keypoints out
        ObservationConfig(cube=False)


@pytest.mark.parametrize("absolute", [True, False])
def test_mirrored_demonstrations_are_the_features_of_the_mirrored_scene(absolute):
    from visirl_learning.agent_env import ACTION_MIRROR, Observer, ObservationConfig, fit_locator_from_demos, mirrored

    seqs, actions = _synthetic_demo_seqs()
    cfg = ObservationConfig(keypoints=False, joints=False, absolute=absolute, mirror=True)
    obs = Observer(4, 64, 1, actions, cfg, fit_locator_from_demos(seqs, actions, 64))
    obs.release = np.array([0.5, 0.0])  # on the plane of symmetry, as the task's target is
    rng = np.random.default_rng(1)
    q, q_prev = seqs[0].q[3].copy(), seqs[0].q[2].copy()
    q[:7] += rng.normal(0, 0.2, 7)
    mirror_q = lambda v: np.where(np.isin(np.arange(9), [0, 2, 4, 6]), -v, v)  # noqa: E731  the Panda's mirror
    cube0, now = np.array([0.4, 0.12]), np.array([0.42, 0.1])
    obs.locate = lambda z: cube0 if z is None else now  # noqa: E731
    obs.start(None)
    f = obs.features(np.zeros((4, 3)), q, q_prev, 3)
    m_cube0, m_now = cube0 * [1, -1], now * [1, -1]
    obs.locate = lambda z: m_cube0 if z is None else m_now  # noqa: E731
    obs.start(None)
    fm = obs.features(np.zeros((4, 3)), mirror_q(q), mirror_q(q_prev), 3)
    np.testing.assert_allclose(fm, obs.mirror_signs() * f, atol=1e-5)
    demos = {"obs": f[None, None].repeat(2, 1), "action": np.ones((1, 1, 5), np.float32), "dense": np.ones((1, 1))}
    both = mirrored(demos, obs)
    assert both["obs"].shape == (2, 2, obs.dim)
    np.testing.assert_allclose(both["obs"][1, 0], fm, atol=1e-5)
    np.testing.assert_array_equal(both["action"][1, 0], ACTION_MIRROR)
    with pytest.raises(ValueError, match="mirror=true .*needs keypoints=false and joints=false"):
        ObservationConfig(keypoints=True)  # mirror is on by default
    with pytest.raises(ValueError, match="mirror=true .*needs keypoints=false and joints=false"):
        ObservationConfig(joints=True)
    default = ObservationConfig()  # the default features: relative, mirrored
    assert default.mirror and not default.keypoints and not default.joints and default.cube and default.absolute


def test_the_q_warmup_keeps_the_cloned_prior_while_the_values_are_untrained():
    rng = np.random.default_rng(0)
    obs = torch.as_tensor(rng.normal(size=(64, 4, 2)), dtype=torch.float32)
    action = torch.as_tensor(rng.uniform(-1, 1, (64, 3, 2)), dtype=torch.float32)
    reward = torch.as_tensor(rng.normal(size=(64, 3)) * 10, dtype=torch.float32)
    demo = torch.zeros(64, dtype=torch.bool)
    agent = TdmpcAgent(2, 2, dataclasses.replace(TINY_AGENT, q_warmup=4), seed=0)
    weights = [agent.update(obs, action, reward, demo, action)["q_weight"] for _ in range(6)]
    assert weights == [0.0, 0.25, 0.5, 0.75, 1.0, 1.0]
    # at weight 0, with no demonstration rows and no entropy term, the prior does not move
    frozen = TdmpcAgent(2, 2, dataclasses.replace(TINY_AGENT, q_warmup=10, entropy_coef=0.0), seed=0)
    before = [p.detach().clone() for p in frozen.model.pi.parameters()]
    frozen.update(obs, action, reward, demo, action)
    assert all(torch.equal(a, b) for a, b in zip(before, frozen.model.pi.parameters()))
    with pytest.raises(ValueError, match="q_warmup"):
        TdmpcConfig(q_warmup=-1)
