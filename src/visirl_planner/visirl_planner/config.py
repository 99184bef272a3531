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
    """Inner update: 'gd' (plain gradient descent, as in the paper), 'adam' (scale-free steps per action), or
    'ngd' (normalised gradient descent: each step moves a plan's whole action sequence by lr in RMS along the
    gradient; scale-free in the cost, and differentiable from the first step, unlike Adam's)."""
    lr_decay: bool = True
    """Shrink the step size linearly to lr/N over the N iterations, so that the last steps refine (Adam's
    steps are ~lr in every coordinate and would otherwise make the plan dither around the optimum)."""
    max_joint_step: float = 0.25
    """Bound on each arm joint's command relative to its current position (rad per 0.2 s step)."""
    max_finger_step: float = 0.04
    """Bound on the finger command relative to its current opening (m per step)."""
    warm_start: bool = True
    """Start each replan from the previous plan shifted by one step (else from u = 0)."""
    warm_start_commands: bool = True
    """Warm-start with the previous plan's absolute commands, re-expressed relative to the joints measured
    now: what the arm did not reach in the last step (fingers blocked by a held cube, tracking lag) stays in
    the plan instead of being dropped by shifting the relative steps."""
    joint_rollout: str = "auto"
    """Planned joints: 'model' (the dynamics model's prediction), 'commanded' (they follow the commands, as a
    position-controlled arm does within a step; keypoints still from the model), or 'auto' (what the cost
    asks for: 'commanded' for task_frame, 'model' for the others)."""
    hold_tolerance: float = 0.01
    """Phase stopping (for goals with gates, task_frame's grasp and release): the goal is not moved past a gate
    until the measured grasp point is within this distance (m) of it."""
    max_hold: int = 10
    """At most this many 5 Hz steps of waiting at one gate, then the goal moves on anyway (0: never wait)."""
    max_retries: int = 2
    """Retries per episode when the cost sees that an attempt failed (task_frame: the fingers closed on nothing
    or on the cube's edge): go back to the start pose, make a new goal from what is seen there, try again
    (0: off)."""
    retry_home_tolerance: float = 0.03
    """m: how close to the start pose the grasp frame must come back before the new goal is made."""
    retry_return_steps: int = 15
    """At most this many 5 Hz steps on the way back; then the new goal is made anyway."""
    within_data_weight: float = 0.0
    """Penalty weight on planned arm joints beyond `within_data_sigma` std of the dynamics' training data
    (0 = off): a trust region against exploiting the model where it has no data."""
    within_data_sigma: float = 2.0
    """Width of that region in standard deviations."""
    disagreement_weight: float = 0.0
    """Penalty weight on the dynamics ensemble's disagreement along the plan (costs.EnsembleDisagreement: the
    members' keypoint variance, px^2, summed over plan steps); 0: off. An uncertainty-aware planner: plans stay
    where the learned model's members agree."""
    track: bool = False
    """See at every decision: re-locate the cube (until the grasp) and the target in each frame's keypoints and
    re-aim the goal (visirl_planner.tracking; costs with `aim`, i.e. task_frame). False: the goal is made from
    the first frame (and again on a retry)."""
    track_clear_radius: float = 0.15
    """m: the cube is taken to be hidden while the grasp frame is closer than this to it (its estimate held):
    its keypoint is within 1.8 cm (p90) of it beyond 15 cm, 5-12 cm off within 10 cm (one camera, 96 px)."""
    track_target_clear_radius: float = 0.2
    """m: the same for the target cube (the hand, and the cube it carries, cover it from farther: its keypoint
    is within 1.1 cm (p90) beyond 20 cm, 1.6-2.6 cm off (median) closer)."""
    track_target_moves: bool = False
    """Whether the target may be seen to move within an episode (confirmed jumps, as for the cube). False: it
    stays where it was first seen, refined by measurements near that place (no scene family moves it during an
    episode, and the arm covering its keypoint gave false moves)."""
    track_gate: float = 0.02
    """m: a measurement within this of the estimate refines it; farther, it must be confirmed (see tracking)."""
    track_agree: float = 0.015
    """m: two consecutive far measurements this close to each other confirm that the object moved."""
    track_smoothing: float = 0.5
    """Weight of a new measurement in the estimate (exponential smoothing, (0, 1])."""
    wrist_position: bool = False
    """With track and a wrist camera: the cube's position from the wrist image (its pixels' centroid through the
    camera's calibration, visirl_description.cameras.WristCamera) whenever the whole cube is in view, instead of
    the scene camera's keypoint, which the hand hides near the grasp."""
    reapproach_height: float = 0.08
    """m: with track, when the cube is seen to have moved before the grasp while the hand is less than this
    above the grasp height, the goal goes back to its last row at least this high (the hand comes down onto
    the cube's new place from above). 0: never."""
    grasp_yaw_weight: float = 0.0
    """With track and a wrist camera (SimConfig.wrist_camera): weight of the term that turns the hand to the
    cube's yaw seen in the wrist image (visirl_perception.wrist_cube), mod 90 deg, until the grasp; the grasp gate
    also waits for it. 0: the hand's yaw is left to the demonstration's path."""
    wrist_yaw: bool = False
    """With a wrist camera, for costs that turn the hand without kinematics (keypoint_frame's `turn`): at
    every decision until the grasp, joint 7's goal squares the fingers with the cube's angle seen in the wrist
    image (visirl_perception.wrist_cube.image_angle, mod 90 deg), and the grasp gate waits for it. Needs no `track`."""
    population: int = 64
    """CEM: action sequences sampled per generation."""
    elites: int = 8
    """CEM: best sequences refitted per generation."""
    init_std: float = 0.5
    """CEM: initial std as a fraction of the action bounds."""
    seed: int = 0
    """Seed of the sampling planner."""

    @property
    def uses_wrist(self) -> bool:
        """Whether this controller reads a wrist camera (track with grasp_yaw_weight > 0 or wrist_position, or
        wrist_yaw): the simulator must render one (SimConfig.wrist_camera)."""
        return (self.track and (self.grasp_yaw_weight > 0 or self.wrist_position)) or self.wrist_yaw

    def __post_init__(self) -> None:
        if self.planner not in PLANNERS:
            raise ValueError(f"MpcConfig: planner must be one of {', '.join(PLANNERS)}, got {self.planner!r}")
        if self.optimizer not in ("gd", "adam", "ngd"):
            raise ValueError(f"MpcConfig: optimizer must be 'gd', 'adam' or 'ngd', got {self.optimizer!r}")
        if not 1 <= self.horizon <= 100 or not 1 <= self.iterations <= 1000:
            raise ValueError("MpcConfig: horizon in [1, 100], iterations in [1, 1000]")
        if not self.lr > 0 or not self.max_joint_step > 0 or not self.max_finger_step > 0:
            raise ValueError("MpcConfig: lr, max_joint_step and max_finger_step must be positive")
        if self.joint_rollout not in ("auto", "model", "commanded"):
            raise ValueError(f"MpcConfig: joint_rollout must be auto, model or commanded, got {self.joint_rollout!r}")
        if not self.hold_tolerance > 0 or self.max_hold < 0:
            raise ValueError("MpcConfig: hold_tolerance > 0, max_hold >= 0")
        if self.max_retries < 0 or not self.retry_home_tolerance > 0 or self.retry_return_steps < 1:
            raise ValueError("MpcConfig: max_retries >= 0, retry_home_tolerance > 0, retry_return_steps >= 1")
        if self.within_data_weight < 0 or not self.within_data_sigma > 0:
            raise ValueError("MpcConfig: within_data_weight >= 0, within_data_sigma > 0")
        if not self.disagreement_weight >= 0:
            raise ValueError("MpcConfig: disagreement_weight >= 0")
        if not (self.track_clear_radius >= 0 and self.track_target_clear_radius >= 0 and self.track_gate > 0 and self.track_agree > 0
                and 0 < self.track_smoothing <= 1 and self.grasp_yaw_weight >= 0 and self.reapproach_height >= 0):
            raise ValueError("MpcConfig: track_clear_radius, track_target_clear_radius >= 0, track_gate > 0, track_agree > 0, "
                             "0 < track_smoothing <= 1, grasp_yaw_weight >= 0, reapproach_height >= 0")
        if not 2 <= self.population or not 1 <= self.elites < self.population or not self.init_std > 0:
            raise ValueError("MpcConfig: population >= 2, 1 <= elites < population, init_std > 0")
