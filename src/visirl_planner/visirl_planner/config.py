"""Config of the visual MPC (no torch import: CLI flags and ROS parameters are built from it)."""

from __future__ import annotations

from dataclasses import dataclass

PLANNERS = ("gradient", "cem")


@dataclass(frozen=True)
class MpcConfig:
    """Receding-horizon visual MPC: the planner, its horizon and its budget per replan."""

    planner: str = "gradient"
    """'gradient' (Algorithm 1: gradient descent on the actions through the learned rollout) or 'cem'."""
    horizon: int = 10
    """T, planned steps of 0.2 s (5 Hz)."""
    iterations: int = 8
    """N, optimisation iterations per replan (gradient steps, or CEM generations); warm-started replans need
    few (reach validation, 50 seeds: 46/50 at 8, 40/50 at 6)."""
    lr: float = 0.01
    """alpha, the step size on the actions (with 'adam': about the rad each iteration may move each action)."""
    optimizer: str = "adam"
    """Inner update: 'gd' (plain gradient descent, as in the paper) or 'adam' (scale-free steps)."""
    lr_decay: bool = True
    """Shrink the step size linearly to lr/N over the N iterations, so that the last steps refine (Adam's
    steps are ~lr in every coordinate and would otherwise make the plan dither around the optimum)."""
    max_joint_step: float = 0.25
    """Bound on each arm joint's command relative to its current position (rad per 0.2 s step)."""
    max_finger_step: float = 0.04
    """Bound on the finger command relative to its current opening (m per step)."""
    warm_start: bool = True
    """Start each replan from the previous plan shifted by one step (else from u = 0)."""
    population: int = 64
    """CEM: action sequences sampled per generation."""
    elites: int = 8
    """CEM: best sequences refitted per generation."""
    init_std: float = 0.5
    """CEM: initial std as a fraction of the action bounds."""
    seed: int = 0
    """Seed of the sampling planner."""

    def __post_init__(self) -> None:
        if self.planner not in PLANNERS:
            raise ValueError(f"MpcConfig: planner must be one of {', '.join(PLANNERS)}, got {self.planner!r}")
        if self.optimizer not in ("gd", "adam"):
            raise ValueError(f"MpcConfig: optimizer must be 'gd' or 'adam', got {self.optimizer!r}")
        if not 1 <= self.horizon <= 100 or not 1 <= self.iterations <= 1000:
            raise ValueError("MpcConfig: horizon in [1, 100], iterations in [1, 1000]")
        if not self.lr > 0 or not self.max_joint_step > 0 or not self.max_finger_step > 0:
            raise ValueError("MpcConfig: lr, max_joint_step and max_finger_step must be positive")
        if not 2 <= self.population or not 1 <= self.elites < self.population or not self.init_std > 0:
            raise ValueError("MpcConfig: population >= 2, 1 <= elites < population, init_std > 0")
