"""The scripted expert: a phase machine over inverse kinematics (no rclpy).

It moves a gripper target point on straight lines (0.35 m/s, 0.12 m/s near contact) through
approach -> descend -> close -> lift -> carry -> lower -> release -> retreat -> settle -> done,
converts it to arm joint targets with IK (grasp frame pointing down), and reports its phase.
It reads the cube poses as a demonstrator would see them (privileged state) and the measured joints.
Noise options make diverse data for dynamics and keypoint learning.

With `action_space="cartesian"` the expert acts as the end-effector controllers do (the AIRL agent, the Cartesian
visual MPC): every 5 Hz step it reads off the action (visirl_description.actions: grasp-frame step, yaw, finger
opening) that reaches where its own 30 Hz target will be at the end of the step, adds `action_noise_std` of
correlated noise in action units, and executes it through the robot's IK with the command ramped over the step.
Every recorded step's action is then exactly what moved the arm: data a dynamics model of those actions learns
from without the joint-space motions no such action can make (held joint offsets, tilts of the hand).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from visirl_sim.config import SimConfig
from visirl_description.panda import FINGER_UPPER
from visirl_sim.robot import PandaKinematics

PHASES = ("approach", "descend", "close", "lift", "carry", "lower", "release", "retreat", "settle", "done")


@dataclass(frozen=True)
class ExpertConfig:
    """The scripted expert's speeds, heights and noise."""

    speed: float = 0.35
    """Gripper target speed in free space (m/s)."""
    slow_speed: float = 0.12
    """Gripper target speed near contact (m/s): the last part of descend and lower."""
    hover_height: float = 0.12
    """Height of the grasp point above the small cube's centre before descending (m)."""
    carry_height: float = 0.22
    """Grasp-point height while carrying (m)."""
    place_clearance: float = 0.008
    """Gap between the small cube's bottom and the big cube's top when releasing (m)."""
    grasp_depth: float = 0.0
    """Grasp point below the small cube's centre (m); 0 grasps at the centre."""
    arrive_tolerance: float = 0.005
    """A waypoint counts as reached when the measured grasp point is this close (m)."""
    arrive_timeout_steps: int = 30
    """...or after this many control steps of waiting at it."""
    close_steps: int = 12
    """Control steps to close the fingers."""
    release_steps: int = 10
    """Control steps to open the fingers."""
    settle_steps: int = 30
    """Control steps to wait after retreating, for the cube to come to rest."""
    target_noise_std: float = 0.0
    """Std (m) of a slowly varying offset added to the gripper target (0 = off); ~1 cm is harmless."""
    target_noise_corr: float = 0.9
    """Per-step correlation of that offset (AR(1) coefficient in [0, 1))."""
    waypoint_noise_std: float = 0.0
    """Std (m) of per-episode xy offsets of the grasp and place points (0 = off)."""
    joint_noise_std: float = 0.0
    """Std (rad) of white noise on the arm joint targets (0 = off; 0.02 already costs success)."""
    joint_offset_std: float = 0.0
    """Std (rad) of random arm-joint offsets held for `joint_offset_hold` control steps, then redrawn (0 = off):
    commands that vary independently of the motion, so that a dynamics model can tell command from momentum."""
    joint_offset_hold: int = 6
    """Control steps each joint offset is held (6 = one 5 Hz learning step, aligned with steps 0, 6, 12...)."""
    excursion_prob: float = 0.0
    """Probability of a random gripper excursion before approaching (exploration data)."""
    randomize_noise: bool = False
    """Scale every noise std by a factor drawn uniformly in [0, 1] per episode (diverse exploration data)."""
    action_space: str = "joint"
    """"joint": a 30 Hz joint command from the IK of the moving target; "cartesian": a 5 Hz end-effector action
    executed through the robot's IK (module docstring)."""
    action_noise_std: float = 0.0
    """Cartesian action space: std of the noise added to each action dimension (in action units: 1 = a full
    step; 0 = off)."""
    action_noise_corr: float = 0.5
    """Cartesian action space: correlation of that noise from one 5 Hz step to the next (AR(1), in [0, 1))."""
    seed: int = 0
    """Seed of the expert's own noise (combined with the episode seed)."""

    def __post_init__(self) -> None:
        if not (self.speed > 0 and self.slow_speed > 0):
            raise ValueError("ExpertConfig: speeds must be positive")
        if self.close_steps < 1 or self.release_steps < 1 or self.settle_steps < 0:
            raise ValueError("ExpertConfig: close_steps and release_steps >= 1, settle_steps >= 0")
        if min(self.target_noise_std, self.waypoint_noise_std, self.joint_noise_std, self.joint_offset_std) < 0:
            raise ValueError("ExpertConfig: noise std must be >= 0")
        if self.joint_offset_hold < 1:
            raise ValueError("ExpertConfig: joint_offset_hold must be >= 1")
        if not 0 <= self.target_noise_corr < 1 or not 0 <= self.excursion_prob <= 1:
            raise ValueError("ExpertConfig: target_noise_corr in [0, 1), excursion_prob in [0, 1]")
        if self.action_space not in ("joint", "cartesian"):
            raise ValueError(f"ExpertConfig: action_space must be joint or cartesian, got {self.action_space!r}")
        if self.action_noise_std < 0 or not 0 <= self.action_noise_corr < 1:
            raise ValueError("ExpertConfig: action_noise_std >= 0, action_noise_corr in [0, 1)")


def grasp_yaw(cube_yaw: float, cube_xy, target_xy, home_yaw: float) -> float:
    """Gripper yaw for a top-down grasp of a cube with yaw `cube_yaw`.

    The fingers must close on two faces (yaw = cube_yaw + k * 90 deg). Of those, take the one whose
    finger axis lies crosswise to the direction of the big cube, so the 20 cm-long hand does not graze it
    when the cubes are close; then the one of yaw / yaw + 180 deg nearest the home yaw (joint 7 range).
    """
    towards = math.atan2(target_xy[1] - cube_xy[1], target_xy[0] - cube_xy[0])
    best = None
    for k in range(4):
        yaw = cube_yaw + k * math.pi / 2
        # With the grasp frame pointing down, the finger axis is at yaw - 90 deg; crosswise to `towards`
        # means yaw is parallel to it (mod 180 deg).
        misalign = abs(math.sin(yaw - towards))
        home = abs(math.atan2(math.sin(yaw - home_yaw), math.cos(yaw - home_yaw)))
        key = (round(misalign, 6), home)
        if best is None or key < best[0]:
            best = (key, yaw)
    return best[1]


class ScriptedExpert:
    """Phase machine over IK. Call `reset(...)` per episode, then `act(...)` once per control step."""

    def __init__(self, sim: SimConfig | None = None, config: ExpertConfig | None = None,
                 kinematics: PandaKinematics | None = None):
        self.sim = sim or SimConfig()
        self.config = config or ExpertConfig()
        self.kin = kinematics or PandaKinematics()
        self.phase = "done"
        self._dt = 1.0 / self.sim.control_hz

    def reset(self, joint_position: np.ndarray, small_cube_pose: np.ndarray, big_cube_pose: np.ndarray,
              episode_seed: int = 0) -> None:
        cfg, sim = self.config, self.sim
        self.rng = np.random.default_rng([cfg.seed, int(episode_seed) & 0xFFFFFFFF])
        self.noise_scale = float(self.rng.uniform()) if cfg.randomize_noise else 1.0
        self.phase = "approach"
        self.phase_step = 0
        self.target, _ = self.kin.fk(joint_position[:7])
        self.fingers = FINGER_UPPER
        self.offset = np.zeros(3)
        home_pos, home_quat = self.kin.fk(np.asarray(sim.home_joints))
        home_yaw = yaw_of_down_quaternion(home_quat)
        cube_xy = small_cube_pose[:2]
        self.yaw = grasp_yaw(_yaw_of(small_cube_pose[3:]), cube_xy, big_cube_pose[:2], home_yaw)
        wp_std = cfg.waypoint_noise_std * self.noise_scale
        noise = (lambda: self.rng.normal(0, wp_std, 2)) if wp_std else (lambda: 0.0)
        grasp_z = sim.small_cube_size / 2 - cfg.grasp_depth
        self.grasp_point = np.array([*(cube_xy + noise()), max(0.012, grasp_z)])
        place_z = sim.big_cube_size + cfg.place_clearance + sim.small_cube_size / 2 - cfg.grasp_depth
        self.place_point = np.array([*(np.asarray(big_cube_pose[:2]) + noise()), place_z])
        self.steps = 0
        self.joint_offset = np.zeros(7)
        self.excursion = None
        self.ramp = None  # cartesian: the 5 Hz decisions streamed as 30 Hz commands (CommandRamp)
        self.start_command = np.concatenate([np.asarray(joint_position[:7], float), [FINGER_UPPER]])
        self.action_noise = np.zeros(5)
        if cfg.excursion_prob and self.rng.random() < cfg.excursion_prob:
            self.excursion = np.array([self.rng.uniform(*sim.region_x), self.rng.uniform(*sim.region_y),
                                       self.rng.uniform(0.08, 0.3)])

    def _waypoint(self) -> tuple[np.ndarray | None, float]:
        """Where the current phase moves the target, and how fast (None: the phase does not move it)."""
        cfg = self.config
        g, p = self.grasp_point, self.place_point
        if self.phase == "approach":
            if self.excursion is not None:
                return self.excursion, cfg.speed
            return np.array([g[0], g[1], g[2] + cfg.hover_height]), cfg.speed
        if self.phase == "descend":
            near = self.target[2] - g[2] < 0.04
            return g, cfg.slow_speed if near else cfg.speed
        if self.phase == "lift":
            return np.array([g[0], g[1], cfg.carry_height]), cfg.speed
        if self.phase == "carry":
            return np.array([p[0], p[1], cfg.carry_height]), cfg.speed
        if self.phase == "lower":
            near = self.target[2] - p[2] < 0.04
            return p, cfg.slow_speed if near else cfg.speed
        if self.phase == "retreat":
            return np.array([p[0], p[1], cfg.carry_height + 0.05]), cfg.speed
        return None, 0.0

    def _advance(self) -> None:
        self.phase = PHASES[PHASES.index(self.phase) + 1]
        self.phase_step = 0

    def act(self, joint_position: np.ndarray) -> np.ndarray:
        """One control step: the 8-value joint command (7 arm rad + finger m)."""
        if self.config.action_space == "cartesian":
            return self._act_cartesian(joint_position)
        return self._act_joint(joint_position)

    def _act_cartesian(self, joint_position: np.ndarray) -> np.ndarray:
        """The end-effector action of this 5 Hz step, decided at its first control step: the one that reaches the
        joint command `_act_joint` arrives at 6 control steps on (ActionSpace.from_demo), plus noise, turned into
        a joint command by the IK (ActionSpace.command) and ramped to from the last command."""
        from visirl_description.actions import ActionSpace, CommandRamp

        if self.ramp is None:
            self.space, self.ramp = ActionSpace(), CommandRamp(self.sim.control_hz // 5)
            self.ramp.reset(self.start_command)
            self.decisions = 0
        k = self.decisions % self.ramp.per_step
        if k == 0:
            q = np.asarray(joint_position, dtype=np.float64)
            for _ in range(self.ramp.per_step):
                target = self._act_joint(q)
                if self.done:
                    break
            a = self.space.from_demo(q, target)
            cfg = self.config
            if cfg.action_noise_std:
                rho, std = cfg.action_noise_corr, cfg.action_noise_std * self.noise_scale
                self.action_noise = rho * self.action_noise + math.sqrt(1 - rho**2) * self.rng.normal(0, std, 5)
                a = np.clip(a + self.action_noise, -1.0, 1.0)
            self.ramp.decide(self.space.command(a, q))
        self.decisions += 1
        return self.ramp.command(k).copy()

    def _act_joint(self, joint_position: np.ndarray) -> np.ndarray:
        cfg = self.config
        waypoint, speed = self._waypoint()
        if waypoint is not None:
            delta = waypoint - self.target
            dist = float(np.linalg.norm(delta))
            stride = speed * self._dt
            if dist <= stride:
                self.target = waypoint.copy()
                # The arm lags the target: move on once the measured grasp point is there too.
                self.phase_step += 1
                measured, _ = self.kin.fk(joint_position[:7])
                arrived = np.linalg.norm(measured - waypoint) <= cfg.arrive_tolerance
                if arrived or self.phase_step >= cfg.arrive_timeout_steps:
                    if self.phase == "approach" and self.excursion is not None:
                        self.excursion = None  # excursion done: now approach for real
                        self.phase_step = 0
                    else:
                        self._advance()
            else:
                self.target = self.target + delta * (stride / dist)
        else:
            self.phase_step += 1
            if self.phase == "close":
                self.fingers = 0.0
                if self.phase_step >= cfg.close_steps:
                    self._advance()
            elif self.phase == "release":
                self.fingers = FINGER_UPPER
                if self.phase_step >= cfg.release_steps:
                    self._advance()
            elif self.phase == "settle" and self.phase_step >= cfg.settle_steps:
                self._advance()
        if cfg.target_noise_std:
            rho = cfg.target_noise_corr
            std = cfg.target_noise_std * self.noise_scale
            self.offset = rho * self.offset + math.sqrt(1 - rho**2) * self.rng.normal(0, std, 3)
        goal = self.target + self.offset
        goal[2] = max(goal[2], 0.01)
        arm = self.kin.ik(joint_position, goal, self.yaw)
        if cfg.joint_noise_std:
            arm = arm + self.rng.normal(0, cfg.joint_noise_std * self.noise_scale, 7)
        if cfg.joint_offset_std:
            if self.steps % cfg.joint_offset_hold == 0:
                self.joint_offset = self.rng.normal(0, cfg.joint_offset_std * self.noise_scale, 7)
            arm = arm + self.joint_offset
        self.steps += 1
        return np.concatenate([arm, [self.fingers]])

    @property
    def done(self) -> bool:
        return self.phase == "done"


def _yaw_of(quat) -> float:
    """Yaw (rad) of a quaternion xyzw about world z."""
    x, y, z, w = quat
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def yaw_of_down_quaternion(quat) -> float:
    """Yaw of a grasp frame that points down, in the convention of robot.top_down_quaternion."""
    import pybullet as pb

    roll, _pitch, yaw = pb.getEulerFromQuaternion(quat)
    return yaw if roll > 0 else yaw + math.pi
