"""Configuration of the pick-and-place world. One dataclass, validated on construction.

ROS parameters (sim_node), YAML files (src/visirl_bringup/config/sim.yaml) and CLI flags map onto these fields by name.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping

from visirl_compute.configs import from_mapping
from visirl_description.panda import HOME_JOINTS


@dataclass(frozen=True)
class SimConfig:
    """The PyBullet Panda pick-and-place scene, its camera and its timing."""

    image_size: int = 64
    """Camera image width = height in pixels (64-128 is what CPU training is designed for)."""
    camera_eye: tuple[float, float, float] = (1.2, 0.9, 1.0)
    """Camera position in the world frame (m); the robot base is at the origin."""
    camera_target: tuple[float, float, float] = (0.41, -0.03, 0.28)
    """Point the camera looks at (m)."""
    camera_fov_deg: float = 44.0
    """Vertical field of view (degrees)."""
    camera_near: float = 0.05
    """Near clipping plane (m)."""
    camera_far: float = 4.0
    """Far clipping plane (m)."""
    camera_views: int = 1
    """Cameras: 1, or 2 for a second camera (camera2_eye -> camera2_target, same intrinsics) rendered to the
    right of the first in one side-by-side image, image_size high and camera_views x image_size wide. Two
    views fix a point in 3D; one view cannot once the cube leaves the ground."""
    camera2_eye: tuple[float, float, float] = (1.2, -0.95, 1.0)
    """Position of the second camera (m); the default mirrors the first across the x-z plane (84 deg apart)."""
    camera2_target: tuple[float, float, float] = (0.41, 0.03, 0.28)
    """Point the second camera looks at (m)."""
    wrist_camera: bool = False
    """A camera on the hand (eye in hand, as a RealSense on a Panda's hand): looking along the grasp frame's z
    axis from wrist_offset, rendered every control step into Observation.wrist_rgb (wrist_image_size square)
    and published on /wrist_camera/image_raw. It sees the cube from above before the grasp (its yaw:
    visirl_perception.wrist_cube)."""
    wrist_image_size: int = 64
    """Wrist camera image width = height (px)."""
    wrist_fov_deg: float = 70.0
    """Wrist camera vertical field of view (degrees)."""
    wrist_offset: tuple[float, float, float] = (0.06, 0.0, 0.0)
    """Wrist camera position in the hand frame (m): beside the fingers, along the hand's x axis."""
    render_depth: bool = False
    """Also return a depth image (metres) with each observation."""
    render_segmentation: bool = False
    """Also return a segmentation image (body id per pixel, -1 = background)."""
    shadows: bool = False
    """Render shadows (about 1.7x slower with TinyRenderer)."""
    low_poly: bool = True
    """Render the Panda with its collision meshes as visuals: 5-10x faster, physics unchanged."""

    physics_hz: int = 240
    """Physics steps per second."""
    control_hz: int = 30
    """Control (command, camera and joint-state) rate; physics_hz must be a multiple of it."""
    learning_hz: int = 5
    """Rate of the learning data (downsampled from control_hz; control_hz must be a multiple of it)."""
    max_steps: int = 480
    """Episode length limit in control steps (16 s at 30 Hz)."""
    success_hold_s: float = 1.0
    """s the placed cube must stay at rest on the target, released, before the episode counts as a success
    (the episode runs on meanwhile; see visirl_sim.success)."""

    small_cube_size: float = 0.05
    """Edge of the small cube to pick (m)."""
    small_cube_mass: float = 0.1
    """Mass of the small cube (kg)."""
    big_cube_size: float = 0.09
    """Edge of the stationary target cube (m)."""
    big_cube_xy: tuple[float, float] = (0.5, 0.0)
    """Centre of the target cube on the ground (m)."""
    big_cube_jitter: float = 0.0
    """Each reset places the target cube uniformly within +-big_cube_jitter (m) of big_cube_xy, in x and in y
    (from the seed): the *moved-target* scenes use 0.08 (SCENES, `eval --scenes moved_target`), and perception
    data uses it so that a keypoint detector sees the target move. 0: fixed (the default scenes)."""
    push_distance: tuple[float, float] = (0.0, 0.0)
    """*Pushed-cube* scenes: (min, max) m. Once the grasp frame first comes within push_trigger of the small
    cube's centre, the simulator shifts the cube on the ground by a distance uniform in this range, in a random
    direction (both from the seed, drawn apart from the scene so that the scene itself is unchanged; recorded in
    Privileged.push). (0, 0): never (the default scenes); SCENES' pushed_cube uses (0.04, 0.06)."""
    push_trigger: float = 0.10
    """m: grasp frame to small-cube centre distance that triggers the push (pushed-cube scenes only)."""
    region_x: tuple[float, float] = (0.32, 0.68)
    """Range of the small cube's spawn x (m)."""
    region_y: tuple[float, float] = (-0.28, 0.28)
    """Range of the small cube's spawn y (m)."""
    min_cube_distance: float = 0.14
    """Minimum spawn distance between the cube centres (m)."""
    max_yaw_deg: float = 45.0
    """The small cube's yaw is uniform in [-max_yaw_deg, max_yaw_deg]."""
    friction: float = 1.0
    """Lateral friction of the cubes and the fingers (PyBullet multiplies the two; < 0.5 lets cubes slip)."""
    finger_force: float = 40.0
    """Maximum finger force (N)."""
    home_joints: tuple[float, ...] = HOME_JOINTS
    """Arm joint positions at reset (rad), gripper above the workspace pointing down."""

    def __post_init__(self) -> None:
        def check(cond: bool, text: str) -> None:
            if not cond:
                raise ValueError(f"SimConfig: {text}")

        check(16 <= self.image_size <= 512, f"image_size must be in [16, 512], got {self.image_size}")
        check(0 < self.camera_fov_deg < 180, "camera_fov_deg must be in (0, 180)")
        check(0 < self.camera_near < self.camera_far, "need 0 < camera_near < camera_far")
        check(self.camera_views in (1, 2), f"camera_views must be 1 or 2, got {self.camera_views}")
        check(16 <= self.wrist_image_size <= 256, f"wrist_image_size must be in [16, 256], got {self.wrist_image_size}")
        check(10 <= self.wrist_fov_deg <= 120, f"wrist_fov_deg must be in [10, 120], got {self.wrist_fov_deg}")
        check(len(self.wrist_offset) == 3, "wrist_offset needs 3 values (m, hand frame)")
        check(self.physics_hz > 0 and self.control_hz > 0 and self.learning_hz > 0, "rates must be positive")
        check(self.physics_hz % self.control_hz == 0, "physics_hz must be a multiple of control_hz")
        check(self.control_hz % self.learning_hz == 0, "control_hz must be a multiple of learning_hz")
        check(self.max_steps > 0, "max_steps must be positive")
        check(0 < self.success_hold_s <= 10, "success_hold_s must be in (0, 10] s")
        check(0.01 <= self.small_cube_size <= 0.08, "small_cube_size must be in [0.01, 0.08] (the gripper opens 8 cm)")
        check(self.big_cube_size > self.small_cube_size, "big_cube_size must exceed small_cube_size")
        check(self.small_cube_mass > 0, "small_cube_mass must be positive")
        check(self.region_x[0] < self.region_x[1] and self.region_y[0] < self.region_y[1], "empty spawn region")
        check(self.min_cube_distance >= 0, "min_cube_distance must be >= 0")
        check(0 <= self.big_cube_jitter <= 0.1, "big_cube_jitter must be in [0, 0.1] m")
        check(len(self.push_distance) == 2 and 0 <= self.push_distance[0] <= self.push_distance[1] <= 0.15,
              f"push_distance must be (min, max) with 0 <= min <= max <= 0.15 m, got {self.push_distance}")
        check(0.02 <= self.push_trigger <= 0.5, f"push_trigger must be in [0.02, 0.5] m, got {self.push_trigger}")
        check(0 <= self.max_yaw_deg <= 180, "max_yaw_deg must be in [0, 180]")
        check(self.friction > 0 and self.finger_force > 0, "friction and finger_force must be positive")
        check(len(self.home_joints) == 7, "home_joints needs 7 values")
        # The spawn region must admit a cube far enough from the target.
        far = max(math.hypot(x - self.big_cube_xy[0], y - self.big_cube_xy[1])
                  for x in self.region_x for y in self.region_y)
        check(far > self.min_cube_distance, "no spawn position is min_cube_distance away from the big cube")

    @property
    def pushes(self) -> bool:
        """Whether the small cube is pushed once the gripper comes near (push_distance above 0)."""
        return self.push_distance[1] > 0

    @property
    def image_width(self) -> int:
        """Width of the camera image in pixels: camera_views side-by-side views of image_size each."""
        return self.camera_views * self.image_size

    def cameras(self) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
        """(eye, target) of each view, left to right."""
        views = [(self.camera_eye, self.camera_target), (self.camera2_eye, self.camera2_target)]
        return views[: self.camera_views]

    def scene_camera(self, view: int = 0):
        """The calibration of camera `view` (visirl_description.cameras.SceneCamera: its pinhole(image_size)
        gives CameraInfo's K and the optical frame's pose that sim_node publishes on /tf_static)."""
        from visirl_description.cameras import SceneCamera

        eye, target = self.cameras()[view]
        return SceneCamera(tuple(eye), tuple(target), self.camera_fov_deg, self.camera_near, self.camera_far)

    @property
    def substeps(self) -> int:
        """Physics steps per control step."""
        return self.physics_hz // self.control_hz

    @property
    def downsample(self) -> int:
        """Control steps per learning step (30 Hz -> 5 Hz: 6)."""
        return self.control_hz // self.learning_hz

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> "SimConfig":
        """Build from a dict (YAML, ROS parameters); unknown keys are an error naming them."""
        return from_mapping(cls, values)

    def replace(self, **changes: Any) -> "SimConfig":
        return dataclasses.replace(self, **changes)

    def with_scenes(self, scenes: str) -> "SimConfig":
        """This config with the scene family `scenes` (a key of SCENES) applied; ValueError naming them."""
        if scenes not in SCENES:
            raise ValueError(f"unknown scenes {scenes!r} (one of {', '.join(SCENES)})")
        return self.replace(**SCENES[scenes])


SCENES: dict[str, dict[str, Any]] = {
    "default": {},
    "moved_target": {"big_cube_jitter": 0.08},
    "pushed_cube": {"push_distance": (0.04, 0.06)},
}
"""The scene families every evaluation can run (`eval --scenes NAME`): the default scenes (the target cube
fixed at big_cube_xy, the small cube still until grasped); *moved target*: the target cube uniformly within
+-8 cm of big_cube_xy per episode; *pushed cube*: once the gripper first comes within 10 cm of the small cube it
is shifted 4-6 cm on the ground in a random direction. Each is reported as its own row."""
