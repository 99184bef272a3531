"""Messages <-> numpy arrays: the one converter for every node, loader and test.

Shapes: keypoints (K, 3) float32 of (x px, y px, intensity); images (H, W, 3) uint8 RGB; depth images (H, W)
float32 metres;
joint states as name list + float64 arrays. Invalid messages raise `MessageError` with a short
reason whose `kind` lets a node log each kind of problem once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import Image, JointState
from visirl_msgs.msg import Keypoints

#: Channels and dtype of each image encoding we read; everything is converted to RGB uint8.
_ENCODINGS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "mono8": 1}


class MessageError(ValueError):
    """A malformed message. `kind` names the problem (e.g. 'encoding', 'size', 'nan') for log-once."""

    def __init__(self, kind: str, reason: str):
        super().__init__(reason)
        self.kind = kind


# --- time -----------------------------------------------------------------------------------

def stamp_to_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


# --- keypoints ------------------------------------------------------------------------------

def keypoints_to_msg(kp: np.ndarray, width: int, height: int, msg: Keypoints | None = None,
                     points: np.ndarray | None = None, points_frame_id: str = "") -> Keypoints:
    """(K, 3) array of (x px, y px, intensity) -> Keypoints (header left to the caller); with `points` (K, 3) m,
    the 3D keypoints in `points_frame_id` as well."""
    from geometry_msgs.msg import Point

    kp = np.asarray(kp, dtype=np.float32)
    if kp.ndim != 2 or kp.shape[1] != 3:
        raise MessageError("shape", f"keypoints must have shape (K, 3), got {kp.shape}")
    out = Keypoints() if msg is None else msg
    out.width, out.height = int(width), int(height)
    out.x = kp[:, 0].tolist()
    out.y = kp[:, 1].tolist()
    out.intensity = kp[:, 2].tolist()
    if points is not None:
        pts = np.asarray(points, dtype=np.float64)
        if pts.shape != kp.shape:
            raise MessageError("shape", f"3D keypoints must have shape {kp.shape}, got {pts.shape}")
        if not points_frame_id:
            raise MessageError("frame", "3D keypoints need the frame they are in")
        out.points = [Point(x=float(a), y=float(b), z=float(c)) for a, b, c in pts]
        out.points_frame_id = points_frame_id
    return out


def msg_to_observed(msg: Keypoints, expected_k: int | None = None, points: bool = False) -> np.ndarray:
    """What a controller decides from: the image keypoints (K, 3) (x px, y px, intensity), or with `points` the 3D
    keypoints (K, 3) m (MessageError 'missing' for a message without them: keypoint_node runs without
    use_depth)."""
    kp = msg_to_keypoints(msg, expected_k=expected_k)
    if not points:
        return kp
    pts = msg_to_points(msg)
    if pts is None:
        raise MessageError("missing", "keypoints without 3D points (run keypoint_node with use_depth:=true on an "
                                      "RGB-D camera)")
    return pts


def msg_to_points(msg: Keypoints, expected_frame: str | None = None) -> np.ndarray | None:
    """The 3D keypoints of a Keypoints message as (K, 3) float32 m, or None where it carries none; checks
    their count against x, finiteness and (if given) the frame."""
    if not len(msg.points):
        return None
    if len(msg.points) != len(msg.x):
        raise MessageError("length", f"{len(msg.points)} 3D keypoints for {len(msg.x)} image keypoints")
    if expected_frame is not None and msg.points_frame_id != expected_frame:
        raise MessageError("frame", f"3D keypoints in frame '{msg.points_frame_id}', expected '{expected_frame}'")
    pts = np.array([[p.x, p.y, p.z] for p in msg.points], dtype=np.float32)
    if not np.all(np.isfinite(pts)):
        raise MessageError("nan", "3D keypoints contain NaN or inf")
    return pts


def msg_to_keypoints(msg: Keypoints, expected_k: int | None = None) -> np.ndarray:
    """Keypoints -> (K, 3) float32 array; checks equal lengths, finiteness and the expected K."""
    x = np.asarray(msg.x, dtype=np.float32)
    y = np.asarray(msg.y, dtype=np.float32)
    i = np.asarray(msg.intensity, dtype=np.float32)
    if not (len(x) == len(y) == len(i)):
        raise MessageError("length", f"keypoint arrays differ in length: x {len(x)}, y {len(y)}, intensity {len(i)}")
    if expected_k is not None and len(x) != expected_k:
        raise MessageError("count", f"expected {expected_k} keypoints, got {len(x)}")
    kp = np.stack([x, y, i], axis=1)
    if not np.all(np.isfinite(kp)):
        raise MessageError("nan", "keypoints contain NaN or inf")
    return kp


# --- images ---------------------------------------------------------------------------------

def rgb_to_image_msg(rgb: np.ndarray, msg: Image | None = None) -> Image:
    """(H, W, 3) uint8 RGB -> sensor_msgs/Image rgb8 (header left to the caller).

    Assigns bytes, not the array: `Image.data = ndarray` costs ~3 ms, bytes ~2 us.
    """
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise MessageError("shape", f"an RGB image must have shape (H, W, 3), got {rgb.shape}")
    out = Image() if msg is None else msg
    out.height, out.width = int(rgb.shape[0]), int(rgb.shape[1])
    out.encoding = "rgb8"
    out.is_bigendian = 0
    out.step = out.width * 3
    out.data = rgb.tobytes()
    return out


def image_msg_to_rgb(msg: Image, expected_hw: tuple[int, int] | None = None) -> np.ndarray:
    """sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8, mono8) -> (H, W, 3) uint8 RGB copy."""
    enc = msg.encoding.lower()
    channels = _ENCODINGS.get(enc)
    if channels is None:
        raise MessageError("encoding", f"unsupported image encoding '{msg.encoding}' (supported: {', '.join(_ENCODINGS)})")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h <= 0 or w <= 0:
        raise MessageError("size", f"image has size {w}x{h}")
    if expected_hw is not None and (h, w) != tuple(expected_hw):
        raise MessageError("size", f"expected a {expected_hw[1]}x{expected_hw[0]} image, got {w}x{h}")
    if step < w * channels:
        raise MessageError("size", f"image step {step} is smaller than width*channels {w * channels}")
    data = msg.data
    buf = np.frombuffer(data.tobytes() if hasattr(data, "tobytes") else bytes(data), dtype=np.uint8)
    if buf.size < h * step:
        raise MessageError("truncated", f"image data has {buf.size} bytes, {h * step} expected for {w}x{h} {enc}")
    img = buf[: h * step].reshape(h, step)[:, : w * channels].reshape(h, w, channels)
    if enc == "rgb8":
        return img.copy()
    if enc == "bgr8":
        return img[:, :, ::-1].copy()
    if enc == "rgba8":
        return img[:, :, :3].copy()
    if enc == "bgra8":
        return img[:, :, 2::-1].copy()
    return np.repeat(img, 3, axis=2)  # mono8


#: Depth encodings (REP 118): numpy dtype and metres per unit.
_DEPTH_ENCODINGS = {"32FC1": (np.float32, 1.0), "16UC1": (np.uint16, 1e-3)}


def depth_to_image_msg(depth: np.ndarray, msg: Image | None = None) -> Image:
    """(H, W) float32 metres along the optical axis -> sensor_msgs/Image 32FC1 (header left to the caller)."""
    depth = np.ascontiguousarray(depth, dtype=np.float32)
    if depth.ndim != 2:
        raise MessageError("shape", f"a depth image must have shape (H, W), got {depth.shape}")
    out = Image() if msg is None else msg
    out.height, out.width = int(depth.shape[0]), int(depth.shape[1])
    out.encoding, out.is_bigendian, out.step = "32FC1", 0, out.width * 4
    out.data = depth.tobytes()
    return out


def depth_msg_to_array(msg: Image, expected_hw: tuple[int, int] | None = None) -> np.ndarray:
    """A depth sensor_msgs/Image (REP 118: 32FC1 metres or 16UC1 millimetres; 0 or NaN: no reading) -> (H, W)
    float32 metres, 0 where there is no reading."""
    kind = _DEPTH_ENCODINGS.get(msg.encoding.upper())
    if kind is None:
        raise MessageError("encoding", f"unsupported depth encoding '{msg.encoding}' (supported: 32FC1, 16UC1)")
    dtype, scale = kind
    size = np.dtype(dtype).itemsize
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h <= 0 or w <= 0 or step < w * size:
        raise MessageError("size", f"depth image of size {w}x{h} with step {step}")
    if expected_hw is not None and (h, w) != tuple(expected_hw):
        raise MessageError("size", f"expected a {expected_hw[1]}x{expected_hw[0]} depth image, got {w}x{h}")
    data = msg.data
    buf = np.frombuffer(data.tobytes() if hasattr(data, "tobytes") else bytes(data), dtype=np.uint8)
    if buf.size < h * step:
        raise MessageError("truncated", f"depth data has {buf.size} bytes, {h * step} expected for {w}x{h}")
    order = ">" if msg.is_bigendian else "<"
    rows = buf[: h * step].reshape(h, step)[:, : w * size].copy().view(np.dtype(dtype).newbyteorder(order))
    out = rows.astype(np.float32) * np.float32(scale)
    out[~np.isfinite(out)] = 0.0
    return out


# --- transforms -----------------------------------------------------------------------------

def matrix_to_transform(pose: np.ndarray):
    """(4, 4) pose matrix -> geometry_msgs/Transform."""
    from geometry_msgs.msg import Transform
    from scipy.spatial.transform import Rotation

    pose = np.asarray(pose, dtype=np.float64)
    t = Transform()
    t.translation.x, t.translation.y, t.translation.z = map(float, pose[:3, 3])
    t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w = map(float, Rotation.from_matrix(pose[:3, :3]).as_quat())
    return t


def transform_to_matrix(t) -> np.ndarray:
    """geometry_msgs/Transform -> (4, 4) pose matrix; MessageError for a non-finite or zero rotation."""
    from scipy.spatial.transform import Rotation

    q = np.array([t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w], dtype=np.float64)
    p = np.array([t.translation.x, t.translation.y, t.translation.z], dtype=np.float64)
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(p))) or np.linalg.norm(q) < 1e-9:
        raise MessageError("nan", "transform with a non-finite translation or an invalid rotation")
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(q / np.linalg.norm(q)).as_matrix()
    m[:3, 3] = p
    return m


# --- joint states ---------------------------------------------------------------------------

@dataclass
class JointArrays:
    """A JointState as arrays: names (J,), position (J,) rad or m, velocity (J,) rad/s or m/s."""

    names: list[str]
    position: np.ndarray
    velocity: np.ndarray


def joint_state_to_arrays(msg: JointState, expected_names: list[str] | None = None) -> JointArrays:
    """JointState -> arrays ordered as `expected_names` when given (a subset or reordering is fine)."""
    names = list(msg.name)
    pos = np.asarray(msg.position, dtype=np.float64)
    vel = np.asarray(msg.velocity, dtype=np.float64)
    if len(pos) != len(names):
        raise MessageError("length", f"JointState has {len(names)} names but {len(pos)} positions")
    if len(vel) not in (0, len(names)):
        raise MessageError("length", f"JointState has {len(names)} names but {len(vel)} velocities")
    if len(vel) == 0:
        vel = np.zeros_like(pos)
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel))):
        raise MessageError("nan", "JointState contains NaN or inf")
    if expected_names is not None:
        index = {n: k for k, n in enumerate(names)}
        missing = [n for n in expected_names if n not in index]
        if missing:
            raise MessageError("names", f"JointState lacks joints {missing}")
        order = [index[n] for n in expected_names]
        names, pos, vel = list(expected_names), pos[order], vel[order]
    return JointArrays(names, pos, vel)


def arrays_to_joint_state(names: list[str], position: np.ndarray, velocity: np.ndarray | None = None,
                          msg: JointState | None = None) -> JointState:
    out = JointState() if msg is None else msg
    out.name = list(names)
    out.position = np.asarray(position, dtype=np.float64).tolist()
    out.velocity = [] if velocity is None else np.asarray(velocity, dtype=np.float64).tolist()
    out.effort = []
    return out
