"""PyBullet Panda pick-and-place (no rclpy): pick the small cube off the ground, place it on the big cube.

Time: physics at `physics_hz` (240), control at `control_hz` (30): each `step()` applies one joint command,
runs `substeps` physics steps and renders one camera frame. Learning data is the 30 Hz stream
downsampled to 5 Hz (`SimConfig.downsample`).

Observations hold what a real robot has (camera image, joint state); `privileged()` holds what only the
simulator knows (object poses, gripper pose, their image projections) for evaluation and bags only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pybullet as pb
import pybullet_data
from visirl_sim.config import SimConfig
from visirl_sim.success import SuccessMonitor, placed
from visirl_description.panda import ARM_EFFORT, COMMAND_VEL_LIMIT, clamp_command, normalize_command
from visirl_sim.robot import ARM_INDICES, FINGER_INDICES, GRASP_LINK, HAND_LINK, connect, load_panda


@dataclass
class Observation:
    """What the robot senses at one control step."""

    rgb: np.ndarray | None
    """(H, W, 3) uint8 camera image, None when rendering was skipped."""
    joint_position: np.ndarray
    """(9,) rad for panda_joint1..7, m for the two fingers."""
    joint_velocity: np.ndarray
    """(9,) rad/s and m/s."""
    joint_effort: np.ndarray
    """(9,) applied motor torque (N m) / finger force (N)."""
    step: int
    """Control step within the episode."""
    depth: np.ndarray | None = None
    """(H, W) float32 metres along the view axis, when SimConfig.render_depth."""
    segmentation: np.ndarray | None = None
    """(H, W) int32 body id per pixel (-1 background), when SimConfig.render_segmentation."""
    last_command: np.ndarray | None = None
    """(8,) the joint command in force (the last one sent, clamped to the joint limits), as a real robot's
    controller reports it."""
    wrist_rgb: np.ndarray | None = None
    """(h, h, 3) uint8 image of the wrist camera (SimConfig.wrist_camera), None without one."""


class LazyObservation(Observation):
    """An Observation whose images are rendered when first read, in the control step that made it (reading
    them after the simulator has moved on is a RuntimeError). A policy that looks at the camera at 5 Hz then
    pays for 5 renders a second instead of 30; the images are those `observe(render=True)` would have given
    (rendering does not touch the physics)."""

    _IMAGES = ("rgb", "depth", "segmentation", "wrist_rgb")

    def __init__(self, env: "PandaPickPlaceEnv", joint_position, joint_velocity, joint_effort, step: int,
                 last_command) -> None:
        self.__dict__.update(joint_position=joint_position, joint_velocity=joint_velocity,
                             joint_effort=joint_effort, step=step, last_command=last_command,
                             _env=env, _token=env._frame_token(), _images=None)

    def _rendered(self) -> dict:
        if self._images is None:
            if self._env._frame_token() != self._token:
                raise RuntimeError(f"LazyObservation of step {self.step}: its images were first read after the "
                                   "simulator advanced; read them in the step that made them")
            rgb, depth, seg = self._env.render()
            wrist = self._env.render_wrist() if self._env.config.wrist_camera else None
            self.__dict__["_images"] = {"rgb": rgb, "depth": depth, "segmentation": seg, "wrist_rgb": wrist}
            self.__dict__["_env"] = None  # rendered: it holds arrays and numbers only, like an Observation
        return self._images

    def __getattribute__(self, name):
        if name in LazyObservation._IMAGES:
            return object.__getattribute__(self, "_rendered")()[name]
        return object.__getattribute__(self, name)

    def __setattr__(self, name, value) -> None:
        if name in LazyObservation._IMAGES:
            self._rendered()[name] = value
        else:
            self.__dict__[name] = value


@dataclass
class Privileged:
    """Ground truth for evaluation and bags; never a policy input."""

    small_cube_pose: np.ndarray  # (7,) x y z qx qy qz qw
    big_cube_pose: np.ndarray  # (7,)
    gripper_pose: np.ndarray  # (7,) grasp frame (between the fingertips)
    finger_opening: float  # m, distance between the fingers (0 .. 0.08)
    pixels: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (u, v) px of small/big cube, gripper
    push: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Pushed-cube scenes (SimConfig.push_distance): (control step, dx m, dy m) of the push once it happened,
    else empty."""


@dataclass
class Outcome:
    """The task's state after a step."""

    success: bool
    done: bool
    reason: str  # empty while running and on success


def camera_matrices(cfg: SimConfig) -> tuple[list, list]:
    """PyBullet view matrices of every camera (left to right) and the shared projection matrix."""
    views = [pb.computeViewMatrix(eye, target, [0, 0, 1]) for eye, target in cfg.cameras()]
    proj = pb.computeProjectionMatrixFOV(cfg.camera_fov_deg, 1.0, cfg.camera_near, cfg.camera_far)
    return views, proj


def project_points(cfg: SimConfig, points: np.ndarray, view: int = 0, matrices=None) -> np.ndarray:
    """World points (N, 3) m -> (N, 2) pixels (u right, v down) of camera `view` in the side-by-side image.
    matrices: camera_matrices(cfg) if already at hand."""
    views, proj = matrices or camera_matrices(cfg)
    v = np.asarray(views[view]).reshape(4, 4).T
    p = np.asarray(proj).reshape(4, 4).T
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    clip = (p @ v @ np.concatenate([pts, np.ones((len(pts), 1))], axis=1).T).T
    ndc = clip[:, :2] / clip[:, 3:4]
    n = cfg.image_size
    return np.stack([(ndc[:, 0] + 1) * 0.5 * n + view * n, (1 - ndc[:, 1]) * 0.5 * n], axis=1)


class PandaPickPlaceEnv:
    """The pick-and-place world. `reset(seed)` is deterministic: the same seed gives the same episode."""

    def __init__(self, config: SimConfig | None = None):
        self.config = config or SimConfig()
        self.client = connect()
        self.robot = self.small_cube = self.big_cube = -1
        self.big_cube_xy = np.asarray(self.config.big_cube_xy, dtype=float)  # this episode's (see big_cube_jitter)
        self.seed: int | None = None
        self.step_count = 0
        self._resets = 0  # resets so far (LazyObservation's staleness check)
        self._success = SuccessMonitor(self.config)
        self._command = np.zeros(8)
        self._cameras = camera_matrices(self.config)  # (views, projection), fixed for the config
        self._rng = np.random.default_rng(0)
        self._push_plan: tuple[float, np.ndarray] | None = None  # (distance m, candidate directions rad)
        self.push = np.zeros(0)  # (step, dx, dy) once pushed (Privileged.push)

    # --- scene ---------------------------------------------------------------------------

    def reset(self, seed: int, small_cube_xy_yaw: tuple[float, float, float] | None = None) -> Observation:
        """Rebuild the scene (resetSimulation + reload gives bit-identical episodes) with the small cube
        placed from `seed`, or exactly at `small_cube_xy_yaw` (x m, y m, yaw rad) when given."""
        cfg, c = self.config, self.client
        self.seed = int(seed)
        self._resets += 1
        self._rng = np.random.default_rng(self.seed)
        c.resetSimulation()
        c.setPhysicsEngineParameter(fixedTimeStep=1.0 / cfg.physics_hz, numSolverIterations=50,
                                    deterministicOverlappingPairs=1)
        c.setGravity(0, 0, -9.81)
        c.setAdditionalSearchPath(pybullet_data.getDataPath())
        plane = c.loadURDF("plane.urdf")
        # A plain grey ground: the checker texture costs render time and is clutter for keypoints.
        c.changeVisualShape(plane, -1, textureUniqueId=-1, rgbaColor=[0.55, 0.55, 0.52, 1])
        self.robot = load_panda(c, cfg.low_poly, cfg.friction)
        # Drawn only when jittered, so that the scenes of big_cube_jitter = 0 do not depend on it.
        jitter = self._rng.uniform(-cfg.big_cube_jitter, cfg.big_cube_jitter, 2) if cfg.big_cube_jitter else 0.0
        self.big_cube_xy = np.asarray(cfg.big_cube_xy) + jitter
        x, y, yaw = small_cube_xy_yaw if small_cube_xy_yaw is not None else self.sample_small_cube(self._rng)
        half_b, half_s = cfg.big_cube_size / 2, cfg.small_cube_size / 2
        self.big_cube = self._box(half_b, 0.0, (0.2, 0.35, 0.85, 1), (*self.big_cube_xy, half_b), 0.0)
        self.small_cube = self._box(half_s, cfg.small_cube_mass, (0.9, 0.15, 0.1, 1), (x, y, half_s), yaw)
        for i, q in zip(ARM_INDICES, cfg.home_joints):
            c.resetJointState(self.robot, i, q)
        for j in FINGER_INDICES:
            c.resetJointState(self.robot, j, 0.04)
        self._command = np.concatenate([cfg.home_joints, [0.04]])
        self._apply(self._command)
        self.step_count = 0
        self.push = np.zeros(0)
        self._push_plan = None
        if cfg.pushes:
            # a generator of its own, so that the scene drawn above is the same as without pushes
            push_rng = np.random.default_rng([self.seed, 7])
            self._push_plan = (float(push_rng.uniform(*cfg.push_distance)),
                               push_rng.uniform(-math.pi, math.pi, 16))
        self._success.reset()
        return self.observe()

    def sample_small_cube(self, rng: np.random.Generator) -> tuple[float, float, float]:
        """A spawn pose (x, y, yaw) uniform in the region, at least min_cube_distance from the big cube."""
        cfg = self.config
        bx, by = self.big_cube_xy
        while True:
            x = rng.uniform(*cfg.region_x)
            y = rng.uniform(*cfg.region_y)
            if math.hypot(x - bx, y - by) >= cfg.min_cube_distance:
                yaw = math.radians(rng.uniform(-cfg.max_yaw_deg, cfg.max_yaw_deg))
                return float(x), float(y), float(yaw)

    def _box(self, half: float, mass: float, rgba, pos, yaw: float) -> int:
        c = self.client
        col = c.createCollisionShape(pb.GEOM_BOX, halfExtents=[half] * 3)
        vis = c.createVisualShape(pb.GEOM_BOX, halfExtents=[half] * 3, rgbaColor=rgba)
        body = c.createMultiBody(mass, col, vis, basePosition=list(pos),
                                 baseOrientation=pb.getQuaternionFromEuler([0, 0, yaw]))
        c.changeDynamics(body, -1, lateralFriction=self.config.friction, spinningFriction=0.001,
                         rollingFriction=0.0001)
        return body

    # --- control -------------------------------------------------------------------------

    def step(self, command=None, render: bool | str = True) -> tuple[Observation, Outcome]:
        """Apply a joint command (8 or 9 values, see visirl_sim.robot), advance one control step.
        render: True renders the camera(s), False leaves the images None, "lazy" renders them when first read
        (a LazyObservation).

        The command is clamped to the joint position limits; joint speeds are limited to the URDF's
        velocity limits by the motors. None repeats the last command. ValueError for a wrong length,
        NaN or inf (nothing is applied then).
        """
        if command is not None:
            self._command, _ = clamp_command(normalize_command(command))
            self._apply(self._command)
        for _ in range(self.config.substeps):
            self.client.stepSimulation()
        self.step_count += 1
        if self._push_plan is not None:
            self._maybe_push()
        return self.observe(render), self.outcome()

    def _maybe_push(self) -> None:
        """Pushed-cube scenes: the first time the grasp frame is within push_trigger of the small cube, shift
        the cube on the ground (SimConfig.push_distance). Of the episode's candidate directions the first that
        keeps the cube within the spawn region (2 cm of slack) and min_cube_distance from the target is taken;
        if none does, the one that moves it farthest from the target."""
        cfg, c = self.config, self.client
        pos, orn = c.getBasePositionAndOrientation(self.small_cube)
        grip = c.getLinkState(self.robot, GRASP_LINK, computeForwardKinematics=True)[4]
        if np.linalg.norm(np.subtract(grip, pos)) > cfg.push_trigger:
            return
        distance, angles = self._push_plan
        self._push_plan = None
        moves = distance * np.stack([np.cos(angles), np.sin(angles)], axis=1)
        ends = np.asarray(pos[:2]) + moves
        slack = 0.02
        inside = ((ends[:, 0] >= cfg.region_x[0] - slack) & (ends[:, 0] <= cfg.region_x[1] + slack)
                  & (ends[:, 1] >= cfg.region_y[0] - slack) & (ends[:, 1] <= cfg.region_y[1] + slack))
        clear = np.linalg.norm(ends - self.big_cube_xy, axis=1) >= cfg.min_cube_distance
        ok = np.nonzero(inside & clear)[0]
        pick = int(ok[0]) if len(ok) else int(np.argmax(np.linalg.norm(ends - self.big_cube_xy, axis=1)))
        c.resetBasePositionAndOrientation(self.small_cube, [*ends[pick], pos[2]], orn)
        c.resetBaseVelocity(self.small_cube, [0, 0, 0], [0, 0, 0])
        self.push = np.array([self.step_count, *moves[pick]])

    def _apply(self, cmd: np.ndarray) -> None:
        c = self.client
        for i in ARM_INDICES:
            c.setJointMotorControl2(self.robot, i, pb.POSITION_CONTROL, targetPosition=float(cmd[i]),
                                    force=float(ARM_EFFORT[i]), maxVelocity=float(COMMAND_VEL_LIMIT[i]))
        for j in FINGER_INDICES:
            c.setJointMotorControl2(self.robot, j, pb.POSITION_CONTROL, targetPosition=float(cmd[7]),
                                    force=self.config.finger_force, maxVelocity=float(COMMAND_VEL_LIMIT[7]))

    @property
    def last_command(self) -> np.ndarray:
        """The clamped command in effect (8,)."""
        return self._command.copy()

    # --- sensing -------------------------------------------------------------------------

    def joint_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, applied effort), each (9,): arm joints then the two fingers."""
        states = self.client.getJointStates(self.robot, ARM_INDICES + FINGER_INDICES)
        return tuple(np.array([s[k] for s in states]) for k in (0, 1, 3))

    def _frame_token(self) -> tuple[int, int]:
        """Changes whenever the simulator's state may have: each step and each reset."""
        return (self._resets, self.step_count)

    def observe(self, render: bool | str = True) -> Observation:
        pos, vel, eff = self.joint_state()
        if render == "lazy":
            return LazyObservation(self, pos, vel, eff, self.step_count, self._command.copy())
        obs = Observation(None, pos, vel, eff, self.step_count, last_command=self._command.copy())
        if render:
            obs.rgb, obs.depth, obs.segmentation = self.render()
            if self.config.wrist_camera:
                obs.wrist_rgb = self.render_wrist()
        return obs

    def render_wrist(self) -> np.ndarray:
        """(h, h, 3) uint8 wrist-camera image (SimConfig.wrist_camera): from wrist_offset in the hand frame,
        looking along the hand's z axis (the grasp direction), the image's up along the hand's x axis."""
        cfg, c = self.config, self.client
        state = c.getLinkState(self.robot, HAND_LINK, computeForwardKinematics=True)
        rot = np.asarray(pb.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        eye = np.asarray(state[4]) + rot @ np.asarray(cfg.wrist_offset)
        view = pb.computeViewMatrix(eye.tolist(), (eye + rot[:, 2]).tolist(), rot[:, 0].tolist())
        proj = pb.computeProjectionMatrixFOV(cfg.wrist_fov_deg, 1.0, 0.01, 2.0)
        n = cfg.wrist_image_size
        _w, _h, rgba, _d, _s = c.getCameraImage(n, n, view, proj, renderer=pb.ER_TINY_RENDERER,
                                                flags=pb.ER_NO_SEGMENTATION_MASK, lightDirection=[0.6, 0.4, 1.0])
        return np.asarray(rgba, dtype=np.uint8).reshape(n, n, 4)[:, :, :3].copy()

    def render(self):
        """(rgb (H, W, 3) uint8, depth (H, W) m or None, segmentation (H, W) or None) with TinyRenderer;
        W = camera_views x H, the views side by side."""
        cfg = self.config
        n = cfg.image_size
        flags = 0 if cfg.render_segmentation else pb.ER_NO_SEGMENTATION_MASK
        rgbs, depths, segs = [], [], []
        views, proj = self._cameras
        for view in views:
            _w, _h, rgba, depth_buf, seg = self.client.getCameraImage(
                n, n, view, proj, renderer=pb.ER_TINY_RENDERER, shadow=int(cfg.shadows), flags=flags,
                lightDirection=[0.6, 0.4, 1.0])
            rgbs.append(np.asarray(rgba, dtype=np.uint8).reshape(n, n, 4)[:, :, :3])
            if cfg.render_depth:
                z = np.asarray(depth_buf, dtype=np.float32).reshape(n, n)
                near, far = cfg.camera_near, cfg.camera_far
                depths.append((far * near / (far - (far - near) * z)).astype(np.float32))
            if cfg.render_segmentation:
                segs.append(np.asarray(seg, dtype=np.int32).reshape(n, n))
        rgb = np.concatenate(rgbs, axis=1) if len(rgbs) > 1 else rgbs[0].copy()
        depth = np.concatenate(depths, axis=1) if depths else None
        segm = np.concatenate(segs, axis=1) if segs else None
        return rgb, depth, segm

    def project(self, points: np.ndarray, view: int = 0) -> np.ndarray:
        """World points (N, 3) m -> pixel coordinates (N, 2) (u right, v down) in the camera image; `view`
        picks the camera (its u includes the view's offset in the side-by-side image)."""
        return project_points(self.config, points, view, self._cameras)

    def privileged(self) -> Privileged:
        c = self.client
        small = np.concatenate(c.getBasePositionAndOrientation(self.small_cube))
        big = np.concatenate(c.getBasePositionAndOrientation(self.big_cube))
        link = c.getLinkState(self.robot, GRASP_LINK, computeForwardKinematics=True)
        grip = np.concatenate([link[4], link[5]])
        fingers = [s[0] for s in c.getJointStates(self.robot, FINGER_INDICES)]
        pix = self.project(np.stack([small[:3], big[:3], grip[:3]]))
        return Privileged(small, big, grip, float(sum(fingers)),
                          {"small_cube": pix[0], "big_cube": pix[1], "gripper": pix[2]}, self.push.copy())

    # --- task ----------------------------------------------------------------------------

    def _cube_state(self) -> tuple:
        """(position, linear velocity, angular velocity, robot contact count) of the small cube: what
        visirl_sim.success reads in the simulator."""
        c = self.client
        pos, _ = c.getBasePositionAndOrientation(self.small_cube)
        lin, ang = c.getBaseVelocity(self.small_cube)
        return pos, lin, ang, len(c.getContactPoints(self.robot, self.small_cube))

    def is_success(self) -> bool:
        """This step's state is placed (visirl_sim.success.placed): the small cube resting on top of the big
        cube, inside its footprint, released (no robot contact), at rest. Success needs it to last."""
        pos, lin, ang, contacts = self._cube_state()
        return bool(placed(pos, self.big_cube_xy, np.linalg.norm(lin), contacts == 0, self.config,
                           np.linalg.norm(ang)))

    @property
    def longest_placed_steps(self) -> int:
        """The longest run of consecutive placed steps in this episode so far (visirl_sim.success)."""
        return self._success.longest

    def outcome(self) -> Outcome:
        """Success once the placed state has held for SimConfig.success_hold_s (visirl_sim.success); failure
        at max_steps."""
        pos, lin, ang, contacts = self._cube_state()
        if self._success.update(pos, self.big_cube_xy, lin, ang, contacts):
            return Outcome(True, True, "")
        if self.step_count >= self.config.max_steps:
            return Outcome(False, True, self.failure_reason())
        return Outcome(False, False, "")

    def failure_reason(self) -> str:
        """Why the task is not (yet) done, in a few words."""
        cfg, c = self.config, self.client
        pos, _ = c.getBasePositionAndOrientation(self.small_cube)
        held = len(c.getContactPoints(self.robot, self.small_cube)) > 0
        half = cfg.big_cube_size / 2
        inside = abs(pos[0] - self.big_cube_xy[0]) <= half and abs(pos[1] - self.big_cube_xy[1]) <= half
        if pos[2] > cfg.big_cube_size + cfg.small_cube_size / 2 - 0.01 and inside:
            return "cube on target but still held" if held else "cube on target but moving"
        if held:
            return "cube still in the gripper" if pos[2] > cfg.small_cube_size else "gripper touching the cube"
        if pos[2] < cfg.small_cube_size:
            moved = math.hypot(pos[0] - self.big_cube_xy[0], pos[1] - self.big_cube_xy[1]) < cfg.big_cube_size
            return "cube dropped beside the target" if moved else "cube on the ground"
        return "cube leaning on the target"

    def close(self) -> None:
        if self.client is not None:
            self.client.disconnect()
            self.client = None

    def __enter__(self) -> "PandaPickPlaceEnv":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
