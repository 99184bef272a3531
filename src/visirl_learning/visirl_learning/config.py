"""Configs of the learners: bi-level IRL, the baselines and AIRL's training (no torch import: CLI flags and ROS parameters are
built from them)."""

from __future__ import annotations

from dataclasses import dataclass

#: Costs that bi-level IRL can learn (registered in visirl_planner.registry; a test checks the two agree): on
#: image keypoints, and on 3D keypoints.
IMAGE_COSTS = ("weighted", "time_dependent", "rbf", "relational", "task_frame", "keypoint_frame",
               "keypoint_frame_weighted", "keypoint_frame_time_dependent")
#: Costs on 3D keypoints (a dynamics of DynamicsConfig.state "points" under end-effector actions).
POINTS_COSTS = ("points_frame", "points_frame_weighted", "points_frame_time_dependent")
LEARNABLE_COSTS = IMAGE_COSTS + POINTS_COSTS


@dataclass(frozen=True)
class IrlConfig:
    """Bi-level IRL settings."""

    cost: str = "weighted"
    """Cost parameterisation: weighted, time_dependent, rbf, relational, task_frame, keypoint_frame (rbf over
    time), keypoint_frame_weighted or keypoint_frame_time_dependent; on 3D keypoints (a dynamics of state
    "points" under end-effector actions) points_frame (rbf), points_frame_weighted or points_frame_time_dependent."""
    iterations: int = 5000
    """Outer iterations (the paper's default); 0 writes psi as initialised (the untrained cost, prepared on the
    demos: the baseline IRL's contribution is measured against)."""
    outer_lr: float = 1e-3
    """eta, Adam's learning rate on psi."""
    inner_steps: int = 1
    """N, gradient steps on the actions per outer iteration (from u_init = 0)."""
    inner_lr: float = 0.01
    """alpha, the inner gradient step size (with inner_optimizer 'ngd': rad, RMS over the plan's actions)."""
    inner_optimizer: str = "gd"
    """The inner update: 'gd' (the paper's gradient steps), 'ngd' (normalised gradient steps, scale-free in
    the cost like the MPC's Adam: psi then learns the terms' ratios, not the step's size) or 'adam' (the MPC's
    own optimiser, differentiated through)."""
    inner_lr_decay: bool = False
    """Shrink the inner step linearly over the inner steps, as the MPC does (MpcConfig.lr_decay)."""
    inner_horizon: int = 0
    """0: the paper's inner problem, one open-loop plan over each demo's whole length from its first step.
    H > 0: the controller's problem, H-step plans from demo steps (receding windows): the loss scores each
    window's H predicted steps against the demo's (with inner_optimizer 'adam', inner_steps, inner_lr and
    inner_lr_decay set as the MPC runs, IRL differentiates the problem the policy solves)."""
    window_starts: int = 4
    """With inner_horizon > 0: demo steps each outer iteration plans windows from (drawn from (seed, step));
    0: every step."""
    max_joint_step: float = 0.25
    """Inner action bound (rad per 5 Hz step), as in the MPC."""
    max_finger_step: float = 0.04
    """Inner bound on the finger command (m per 5 Hz step), as MpcConfig.max_finger_step."""
    joint_loss_weight: float = 0.0
    """Weight of the joint-state term in L_IRL: + w * sum_t ||q_demo,t - q_hat_t||^2 over the 7 arm joints
    (rad), beside the keypoints (0 = the paper's keypoint-only loss). The state the dynamics predicts is
    keypoints *and* joints; with keypoints alone the inner step can match the demos by moving less."""
    rbf_centres: int = 5
    """J, radial basis functions over time (rbf and relational costs)."""
    posture_weight: float = 15.0
    """keypoint_frame costs: the fixed factor on the posture term's softplus weight (the learned psi scales it
    further); stored with the cost."""
    opening_lead: int = -1
    """points_frame costs: goal rows the finger-opening target may look ahead of the plan's first step (-1: each
    plan step its own row's; 0: the row after the scene's progress over the whole plan); stored with the cost."""
    batch_size: int = 0
    """Demos per outer iteration (0 = all of them)."""
    checkpoint_every: int = 250
    """Outer iterations between checkpoints (and held-out losses)."""
    threads: int = 1
    """torch CPU threads: 1 is as fast as 2 on this problem's small tensors (300 outer iterations: 16.1 vs
    15.9 s on 2 cores), and leaves the other core to a second job."""
    seed: int = 0
    """Seed of the batch order."""

    def __post_init__(self) -> None:
        if self.cost not in LEARNABLE_COSTS:
            learnable = sorted(LEARNABLE_COSTS)
            raise ValueError(f"IrlConfig: unknown cost {self.cost!r} (known: {', '.join(learnable)})")
        if self.opening_lead < -1:
            raise ValueError("IrlConfig: opening_lead >= -1 (-1: per row)")
        if not self.posture_weight >= 0:
            raise ValueError("IrlConfig: posture_weight >= 0")
        if self.iterations < 0 or self.inner_steps < 1 or self.checkpoint_every < 1 or self.rbf_centres < 1:
            raise ValueError("IrlConfig: iterations >= 0; inner_steps, checkpoint_every, rbf_centres >= 1")
        if not (self.outer_lr > 0 and self.inner_lr > 0 and self.max_joint_step > 0 and self.max_finger_step > 0):
            raise ValueError("IrlConfig: outer_lr, inner_lr, max_joint_step and max_finger_step must be positive")
        if self.inner_optimizer not in ("gd", "ngd", "adam"):
            raise ValueError(f"IrlConfig: inner_optimizer must be 'gd', 'ngd' or 'adam', got {self.inner_optimizer!r}")
        if self.inner_horizon < 0 or self.window_starts < 0:
            raise ValueError("IrlConfig: inner_horizon >= 0, window_starts >= 0")
        if not self.joint_loss_weight >= 0:
            raise ValueError("IrlConfig: joint_loss_weight must be >= 0")
        if self.batch_size < 0 or self.threads < 1:
            raise ValueError("IrlConfig: batch_size >= 0, threads >= 1")


@dataclass(frozen=True)
class BcConfig:
    """Behaviour cloning."""

    hidden: int = 128
    """Width of the two hidden layers."""
    iterations: int = 3000
    """Adam steps."""
    batch_size: int = 256
    """Samples per step."""
    lr: float = 1e-3
    """Adam learning rate."""
    seed: int = 0
    """Seed of the weights and batches."""

    def __post_init__(self) -> None:
        if self.hidden < 4 or self.iterations < 1 or self.batch_size < 1 or not self.lr > 0:
            raise ValueError("BcConfig: hidden >= 4, iterations >= 1, batch_size >= 1, lr > 0")


@dataclass(frozen=True)
class FmConfig:
    """Feature-matching IRL (projection method)."""

    iterations: int = 20
    """Projection iterations (each plans every demo once)."""
    plan_iterations: int = 30
    """Adam steps of the planner that stands in for the policy of each iteration."""
    plan_lr: float = 0.02
    """That planner's step size."""

    def __post_init__(self) -> None:
        if self.iterations < 1 or self.plan_iterations < 1 or not self.plan_lr > 0:
            raise ValueError("FmConfig: iterations >= 1, plan_iterations >= 1, plan_lr > 0")


@dataclass(frozen=True)
class ReplayConfig:
    """Conditioned demo replay: the demonstrations' 5 Hz command trajectories regressed (ridge, linear) on the
    start keypoints of their scene, replayed open loop. A reference with no dynamics, cost or feedback."""

    ridges: tuple[float, ...] = (1.0, 3.0, 10.0, 30.0)
    """Ridge strengths tried; kept: the one with the lowest leave-one-out error of the arm command at the demos'
    grasp step (the grasp pose decides the task)."""

    def __post_init__(self) -> None:
        if not self.ridges or min(self.ridges) <= 0:
            raise ValueError("ReplayConfig: ridges must be a non-empty list of positive values")


REWARDS = ("airl", "privileged")


@dataclass(frozen=True)
class AirlConfig:
    """Training of the AIRL / TD-MPC agent in the simulator (the agent, discriminator and action space have
    their own configs: TdmpcConfig, DiscriminatorConfig, ActionConfig)."""

    reward: str = "airl"
    """'airl' (the discriminator's reward) or 'privileged' (the reference: a dense reward from the simulator's
    poses; the agent's inputs stay keypoints and joints)."""
    minutes: float = 6.0
    """Wall-clock budget (min) of the whole training, over all resumed runs; 0: no limit (then `steps`)."""
    steps: int = 0
    """Environment decisions to train for (0: until the time budget)."""
    episode_steps: int = 50
    """Decisions (5 Hz) per training episode: 10 s, the demonstrations take 5.4-6.4 s."""
    seed_steps: int = 1000
    """First decisions that act with the sampled prior instead of planning (exploration seeded by BC); when
    they are done, as many world-model updates run at once (TD-MPC2's seeding)."""
    pretrain_iterations: int = 3000
    """Behaviour-cloning steps of the prior on the demonstrations before interaction."""
    model_pretrain_iterations: int = 300
    """World-model updates on the demonstrations alone before interaction."""
    demo_fraction: float = 0.25
    """Share of each world-model batch drawn from the demonstrations."""
    batch_size: int = 128
    """Sub-trajectories per world-model update."""
    updates_per_step: int = 1
    """World-model updates after each decision (once the seed steps are done)."""
    disc_every: int = 2
    """A discriminator update every this many decisions."""
    buffer_episodes: int = 4000
    """Agent episodes the replay buffer keeps (oldest dropped)."""
    eval_every: int = 2500
    """Decisions between evaluations of true success."""
    eval_episodes: int = 10
    """Scenes per evaluation (seeds eval_seed, eval_seed + 1, ...: development seeds, never the held-out ones)."""
    eval_seed: int = 30000
    """First evaluation seed."""
    eval_steps: int = 80
    """Decisions per evaluation episode (80: the simulator's 16 s episode)."""
    train_seed: int = 100000
    """Scene seed of the first training episode (then + 1 per episode)."""
    checkpoint_every: int = 2500
    """Decisions between checkpoints."""
    threads: int = 1
    """torch CPU threads."""
    seed: int = 0
    """Seed of the networks, the planner and the batches."""

    def __post_init__(self):
        if self.reward not in REWARDS:
            raise ValueError(f"AirlConfig.reward must be one of {', '.join(REWARDS)}, got {self.reward!r}")
        if self.minutes < 0 or self.steps < 0 or (self.minutes == 0 and self.steps == 0):
            raise ValueError("AirlConfig: minutes and steps must be >= 0 and one of them > 0")
        if min(self.episode_steps, self.batch_size, self.disc_every, self.buffer_episodes, self.eval_every,
               self.checkpoint_every, self.threads, self.eval_steps) < 1:
            raise ValueError("AirlConfig: episode_steps, batch_size, disc_every, buffer_episodes, eval_every, "
                             "eval_steps, checkpoint_every and threads must be >= 1")
        if min(self.seed_steps, self.pretrain_iterations, self.model_pretrain_iterations, self.updates_per_step,
               self.eval_episodes) < 0:
            raise ValueError("AirlConfig: seed_steps, pretrain iterations, updates_per_step, eval_episodes >= 0")
        if not 0 <= self.demo_fraction <= 1:
            raise ValueError("AirlConfig.demo_fraction must be in [0, 1]")
