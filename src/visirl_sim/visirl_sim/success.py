"""The task's success predicate (no rclpy), once: in the simulator, and re-checked from a recorded episode.

A step is *placed* when the small cube rests on top of the big cube, inside its footprint, released, and at
rest. An episode succeeds once that has held for `SimConfig.success_hold_s` (1 s = 30 control steps) without a
break; the episode runs on meanwhile, so a cube still settling, sliding off or dragged by the hand breaks the
streak and is not counted.

The two sources differ in what they can see, and only there:

| quantity | in the simulator (`SuccessMonitor.update`) | from a bag (`success_from_episode`) |
|---|---|---|
| released | no contact point between robot and cube | fingers open wider than the cube + 5 mm, or the grasp frame > 6 cm from the cube (contacts are not recorded) |
| at rest | the cube's instantaneous linear speed < 2 cm/s and angular speed < 0.5 rad/s | the forward-difference speed to the next control step < 2 cm/s (the last step: from the one before; no velocities in bags, and a backward difference lags the simulator's velocity by a step); the first step of the final streak is exempt (the step the cube comes to rest, which a difference cannot resolve) |

Everything else (on top, inside, the streak length, the target's position: where the big cube is this
episode) is the same function of the same poses. `./visirl eval --record` checks that both agree on every
episode and fails when they do not.
"""

from __future__ import annotations

import numpy as np

from visirl_sim.config import SimConfig

REST_SPEED = 0.02
"""m/s: the cube is at rest below this linear speed."""
REST_SPIN = 0.5
"""rad/s: and below this angular speed (simulator only)."""
TOP_SLACK = 0.01
"""m: the cube's centre may sit this much below the target's top + half its edge (contact penetration)."""
RELEASE_CLEARANCE = 0.005
"""m (bags): fingers opened this much wider than the cube have let go of it."""
RELEASE_DISTANCE = 0.06
"""m (bags): or the grasp frame is this far from the cube's centre."""


def hold_steps(cfg: SimConfig) -> int:
    """Control steps the placed state must last: success_hold_s at control_hz, at least 1."""
    return max(1, int(round(cfg.success_hold_s * cfg.control_hz)))


def on_target(cube_xyz, target_xy, cfg: SimConfig) -> np.ndarray:
    """(...,) bool: cube centres (..., 3) m on top of the big cube centred at target_xy (..., 2), inside its
    footprint."""
    cube_xyz = np.asarray(cube_xyz, dtype=np.float64)
    half = cfg.big_cube_size / 2
    on_top = cube_xyz[..., 2] > cfg.big_cube_size + cfg.small_cube_size / 2 - TOP_SLACK
    inside = np.all(np.abs(cube_xyz[..., :2] - np.asarray(target_xy, dtype=np.float64)) <= half, axis=-1)
    return on_top & inside


def placed(cube_xyz, target_xy, speed, released, cfg: SimConfig, spin=0.0) -> np.ndarray:
    """(...,) bool: on the target, released and at rest (speed m/s, spin rad/s)."""
    return (on_target(cube_xyz, target_xy, cfg) & np.asarray(released, dtype=bool)
            & (np.asarray(speed) < REST_SPEED) & (np.asarray(spin) < REST_SPIN))


class SuccessMonitor:
    """The simulator's side: `update` once per control step with what PyBullet knows; `success` once the
    placed state has held for hold_steps(cfg) consecutive steps."""

    def __init__(self, cfg: SimConfig):
        self.cfg = cfg
        self.needed = hold_steps(cfg)
        self.streak = 0
        self.longest = 0
        """The longest placed streak so far (steps): what a shorter hold would have counted (>= 5: the old,
        5-step predicate)."""

    def reset(self) -> None:
        self.streak = self.longest = 0

    def update(self, cube_xyz, target_xy, linear_velocity, angular_velocity, robot_contacts: int) -> bool:
        """This step's state; returns whether the episode has now succeeded."""
        ok = bool(placed(cube_xyz, target_xy, np.linalg.norm(linear_velocity), robot_contacts == 0, self.cfg,
                         np.linalg.norm(angular_velocity)))
        self.streak = self.streak + 1 if ok else 0
        self.longest = max(self.longest, self.streak)
        return self.success

    @property
    def success(self) -> bool:
        return self.streak >= self.needed


LOOSE_HOLD_STEPS = 5
"""A looser count of a success: 5 placed steps (0.17 s), shown beside the predicate's own
(EpisodeResult.longest_placed_steps)."""


def placed_steps(small_cube, big_cube, gripper, finger_opening, cfg: SimConfig, at_rest: bool = True) -> np.ndarray:
    """The bag's side, per control step: (T,) bool from the recorded privileged poses of one episode (30 Hz):
    small_cube, big_cube, gripper (T, >= 3) m and finger_opening (T,) m; at_rest=False leaves the speed out."""
    pos = np.asarray(small_cube, dtype=np.float64)[:, :3]
    step = np.linalg.norm(np.diff(pos, axis=0), axis=1) * cfg.control_hz
    # the motion out of each step (the last: into it): the simulator's velocity after a step is that of its last
    # physics substep, and a cube coming to rest moved during the step before more than it still moves
    speed = np.concatenate([step, step[-1:]]) if len(step) else np.zeros(len(pos))
    released = ((np.asarray(finger_opening) > cfg.small_cube_size + RELEASE_CLEARANCE)
                | (np.linalg.norm(np.asarray(gripper)[:, :3] - pos, axis=1) > RELEASE_DISTANCE))
    return placed(pos, np.asarray(big_cube)[:, :2], speed if at_rest else np.zeros(len(pos)), released, cfg)


def success_from_episode(episode, cfg: SimConfig) -> bool:
    """Whether a recorded episode (visirl_sim.dataset.Episode at the control rate) ends in success: its last
    hold_steps(cfg) steps are all placed (an episode stops at the step its success is decided). The first of
    them, the step at which the cube comes to rest, may fail the speed test alone: a bag's forward difference
    over the next step cannot resolve the instantaneous speed there (seen at 2.1-6.5 cm/s where the simulator's
    was under 2 cm/s, as the fingers opened; docs/benchmarks.md#seeing-ros)."""
    n = hold_steps(cfg)
    args = (episode.small_cube, episode.big_cube, episode.gripper, episode.finger_opening, cfg)
    ok = placed_steps(*args)
    if len(ok) < n:
        return False
    if np.all(ok[-n:]):
        return True
    return bool(np.all(ok[len(ok) - n + 1:]) and placed_steps(*args, at_rest=False)[len(ok) - n])


def success_from_bag(path, cfg: SimConfig) -> bool:
    """success_from_episode of the bag at `path` (read at the control rate)."""
    from visirl_sim.dataset import load_episode

    return success_from_episode(load_episode(path, rate_hz=None, control_hz=cfg.control_hz), cfg)
