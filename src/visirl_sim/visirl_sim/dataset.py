"""Episode bags -> numpy arrays, downsampled from the 30 Hz control rate to the 5 Hz learning rate.

No rclpy: messages are decoded with the rosbags library from the schemas of the workspace (or of the bag),
so training code runs without a ROS graph. Shapes use T for the number of (downsampled) steps.

Alignment: camera image, joint state, privileged state and episode status of one control step share a
header stamp. Commands carry no stamp; the bags are recorded in lockstep (one command per step, in order),
so command k answers step k. At 5 Hz, step t is control step 6t and its action u_t is the command in force
at the end of the interval (control step 6t + 5): the joint target the arm is driven to over those 0.2 s.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from visirl_description.cameras import PinholeCamera
from visirl_description.panda import BASE_FRAME
from visirl_ros.bag import BagError, BagReader, ensure_type, workspace_typestore
from visirl_ros.convert import MessageError, depth_msg_to_array
from visirl_ros.transforms import StaticTransforms

_STAMPED = {
    "/camera/image_raw": "image",
    "/joint_states": "joints",
    "/visirl/privileged": "privileged",
    "/visirl/episode": "episode",
}


@dataclass
class Episode:
    """One recorded episode as arrays (T steps at `rate_hz`)."""

    name: str
    rate_hz: float
    step: np.ndarray  # (T,) control-step index (30 Hz) of each sample
    stamp_ns: np.ndarray  # (T,) sim time
    images: np.ndarray  # (T, H, W, 3) uint8 RGB
    joint_position: np.ndarray  # (T, 9) rad / m
    joint_velocity: np.ndarray  # (T, 9)
    action: np.ndarray  # (T, 8) joint-position command held over the step (last one repeats)
    small_cube: np.ndarray  # (T, 7) privileged pose, x y z qx qy qz qw
    big_cube: np.ndarray  # (T, 7)
    gripper: np.ndarray  # (T, 7) grasp frame
    finger_opening: np.ndarray  # (T,) m
    pixels: np.ndarray  # (T, 3, 2) image projections (u, v) px of small cube, big cube, gripper
    phase: list[str] = field(default_factory=list)  # (T,) controller phase reported at each step
    depth: np.ndarray | None = None  # (T, H, W) float32 m along the optical axis (0: no reading), if recorded
    camera: PinholeCamera | None = None  # the calibration the bag carries (CameraInfo + /tf_static), if it does
    seed: int = -1
    success: bool = False
    reason: str = ""

    def __len__(self) -> int:
        return len(self.step)


def _decode(store, data: bytes, type_name: str):
    """rosbags CDR decode; retries without the 4 padding bytes Fast CDR appends after an empty last sequence."""
    try:
        return store.deserialize_cdr(data, type_name)
    except Exception:
        if len(data) >= 4 and data[-4:] == b"\x00\x00\x00\x00":
            return store.deserialize_cdr(data[:-4], type_name)
        raise


DEPTH_TOPIC = "/camera/depth/image_raw"
CALIBRATION_TOPICS = ("/camera/camera_info", "/tf_static")


def _camera(path: Path, info, tf_messages: list) -> PinholeCamera | None:
    """The colour camera's calibration as a recorded graph published it: CameraInfo's K and the pose of its
    optical frame (the info's frame_id) in the robot's base frame from /tf_static; None without either."""
    if info is None or not tf_messages:
        return None
    transforms = StaticTransforms()
    try:
        for msg in tf_messages:
            transforms.add(msg.transforms)
        pose = transforms.lookup(BASE_FRAME, str(info.header.frame_id))
        if pose is None:
            raise BagError(f"{path}: /tf_static does not connect {info.header.frame_id!r} to {BASE_FRAME!r}")
        return PinholeCamera(np.asarray(info.k, dtype=np.float64).reshape(3, 3), pose)
    except (MessageError, ValueError) as exc:
        raise BagError(f"{path}: bad camera calibration: {exc}") from None


def _stamp(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def load_episode(path: str | Path, rate_hz: float | None = 5.0, control_hz: int = 30) -> Episode:
    """Read one episode bag. rate_hz=None keeps every control step; otherwise control_hz must be a multiple."""
    path = Path(path)
    every = 1 if rate_hz is None else control_hz // int(rate_hz)
    if rate_hz is not None and control_hz % int(rate_hz):
        raise ValueError(f"rate_hz {rate_hz} does not divide the control rate {control_hz}")
    store = workspace_typestore()
    steps: dict[int, dict] = {}
    commands: list[np.ndarray] = []
    with BagReader(path) as bag:
        topics = bag.topics()
        missing = [t for t in list(_STAMPED) + ["/joint_commands"] if t not in topics]
        if missing:
            raise BagError(f"{path}: not an episode bag (no {', '.join(missing)})")
        for info in topics.values():
            ensure_type(store, info.type)
        depths: dict[int, object] = {}
        info, tf_messages = None, []
        optional = [t for t in (DEPTH_TOPIC, *CALIBRATION_TOPICS) if t in topics]
        for m in bag.messages(list(_STAMPED) + ["/joint_commands"] + optional):
            msg = _decode(store, m.data, m.type)
            if m.topic == "/joint_commands":
                commands.append(np.asarray(msg.data, dtype=np.float64))
            elif m.topic == DEPTH_TOPIC:
                depths[_stamp(msg)] = msg
            elif m.topic == "/camera/camera_info":
                info = msg
            elif m.topic == "/tf_static":
                tf_messages.append(msg)
            else:
                steps.setdefault(_stamp(msg), {})[_STAMPED[m.topic]] = msg
    complete = sorted(s for s, parts in steps.items() if len(parts) == len(_STAMPED))
    if not complete:
        raise BagError(f"{path}: no complete step (image, joint state, privileged state and status)")
    rows = [steps[s] for s in complete]
    control_steps = np.array([int(r["episode"].step) for r in rows])
    # Command k answers step k (lockstep); past the last command the last one stays in force.
    cmd = np.stack(commands) if commands else np.zeros((0, 8))
    if len(cmd) and cmd.shape[1] == 9:
        cmd = np.concatenate([cmd[:, :7], cmd[:, 7:].mean(axis=1, keepdims=True)], axis=1)
    keep = [i for i, s in enumerate(control_steps) if s % every == 0]

    def action_at(i: int) -> np.ndarray:
        k = min(i + every - 1, len(cmd) - 1)
        if k < 0:
            joints = np.asarray(rows[i]["joints"].position)
            return np.concatenate([joints[:7], [joints[7]]])
        return cmd[k]

    def arr(key, fn):
        return np.stack([fn(rows[i][key]) for i in keep])

    def pose(msg, name):
        p = msg.poses[list(msg.names).index(name)]
        return np.array([p.position.x, p.position.y, p.position.z,
                         p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w])

    def image(msg):
        h, w = int(msg.height), int(msg.width)
        if msg.encoding != "rgb8":
            raise BagError(f"{path}: image encoding {msg.encoding}, expected rgb8")
        return np.asarray(msg.data, dtype=np.uint8).reshape(h, int(msg.step))[:, : 3 * w].reshape(h, w, 3)

    depth = None
    if depths:
        missing_depth = [complete[i] for i in keep if complete[i] not in depths]
        if missing_depth:
            raise BagError(f"{path}: {len(missing_depth)} steps have no depth image (first at stamp {missing_depth[0]})")
        try:
            depth = np.stack([depth_msg_to_array(depths[complete[i]]) for i in keep])
        except MessageError as exc:
            raise BagError(f"{path}: {exc}") from None
    last = rows[-1]["episode"]
    return Episode(
        name=path.name,
        rate_hz=float(rate_hz or control_hz),
        step=control_steps[keep],
        stamp_ns=np.array([complete[i] for i in keep]),
        images=arr("image", image),
        joint_position=arr("joints", lambda m: np.asarray(m.position, dtype=np.float64)),
        joint_velocity=arr("joints", lambda m: np.asarray(m.velocity, dtype=np.float64)),
        action=np.stack([action_at(i) for i in keep]),
        small_cube=arr("privileged", lambda m: pose(m, "small_cube")),
        big_cube=arr("privileged", lambda m: pose(m, "big_cube")),
        gripper=arr("privileged", lambda m: pose(m, "gripper")),
        finger_opening=arr("privileged", lambda m: np.float64(m.finger_opening)),
        pixels=arr("privileged", lambda m: np.stack([np.asarray(m.pixel_u), np.asarray(m.pixel_v)], axis=1)),
        phase=[rows[i]["episode"].phase for i in keep],
        depth=depth,
        camera=_camera(path, info, tf_messages),
        seed=int(last.seed),
        success=bool(last.success),
        reason=str(last.reason),
    )


def load_dataset_names(folder: str | Path) -> tuple[list[str], int]:
    """(episode bag names, control rate Hz) listed in a `demos` / `collect` folder's episodes.yaml."""
    folder = Path(folder)
    index = folder / "episodes.yaml"
    if not folder.is_dir():
        raise BagError(f"{folder}: no such data folder")
    if not index.is_file():
        raise BagError(f"{folder}: no episodes.yaml (not a folder written by ./visirl demos or collect)")
    try:
        meta = yaml.safe_load(index.read_text())
        names = [e["bag"] for e in meta["episodes"]]
        control_hz = int(meta.get("control_hz", 30))
    except Exception as exc:
        raise BagError(f"{index}: unreadable: {exc}") from None
    if not names:
        raise BagError(f"{folder}: episodes.yaml lists no episodes")
    return names, control_hz


def load_dataset(folder: str | Path, rate_hz: float | None = 5.0) -> list[Episode]:
    """Every episode of a `demos` / `collect` folder (listed in its episodes.yaml), in order."""
    names, control_hz = load_dataset_names(folder)
    return [load_episode(Path(folder) / n, rate_hz, control_hz) for n in names]
