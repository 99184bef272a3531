"""rosbag2 bags (metadata.yaml version 9, MCAP or SQLite 3) through the rosbags library. No rclpy.

Messages go in and out as CDR bytes exactly as rclpy (de)serialises them; message definitions come
from the workspace's installed .msg files (any package on AMENT_PREFIX_PATH, ours included), so the
bags carry their schemas and tools without our code (rosbags, the mcap CLI, mcap-ros2-support) can read
them. Every failure to open or read a bag raises `BagError` with a one-line message naming the path.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import yaml
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
_QOS_ZERO_TIME = QosTime(0, 0)


class BagError(RuntimeError):
    """A bag that cannot be written, opened or read; the message names the path and the reason."""


# --- message definitions from the workspace --------------------------------------------------

def find_msg_file(type_name: str, prefixes: Sequence[str] | None = None) -> Path | None:
    """Path of share/<pkg>/msg/<Name>.msg for 'pkg/msg/Name' on AMENT_PREFIX_PATH, or None."""
    pkg, kind, name = type_name.split("/")
    if prefixes is None:
        prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for prefix in prefixes:
        path = Path(prefix) / "share" / pkg / kind / f"{name}.msg"
        if path.is_file():
            return path
    return None


def workspace_typestore(extra_types: Sequence[str] = ()) -> Typestore:
    """The ROS 2 Jazzy typestore plus the given types (and their dependencies) from the workspace."""
    store = get_typestore(Stores.ROS2_JAZZY)
    for name in extra_types:
        ensure_type(store, name)
    return store


def ensure_type(store: Typestore, type_name: str) -> None:
    """Register `type_name` and every message type it uses, from the workspace .msg files."""
    pending, seen = [type_name], set()
    found: dict = {}
    while pending:
        name = pending.pop()
        if name in seen or name in store.fielddefs:
            continue
        seen.add(name)
        path = find_msg_file(name)
        if path is None:
            raise BagError(f"message type '{name}' has no .msg file in the workspace (AMENT_PREFIX_PATH)")
        types = get_types_from_msg(path.read_text(), name)
        found.update(types)
        for _consts, fields in types.values():
            for _fname, desc in fields:
                pending.extend(_referenced_types(desc))
    if found:
        store.register(found)


def _referenced_types(desc) -> list[str]:
    """Message type names inside a rosbags field descriptor (nested tuples)."""
    out = []
    if isinstance(desc, str):
        if re.match(r"^[A-Za-z0-9_]+/msg/[A-Za-z0-9_]+$", desc):
            out.append(desc)
    elif isinstance(desc, tuple):
        for item in desc:
            out.extend(_referenced_types(item))
    return out


# --- QoS ---------------------------------------------------------------------------------------

def make_qos(reliable: bool = True, transient_local: bool = False, depth: int = 10) -> Qos:
    """A rosbags QoS record for metadata.yaml (offered_qos_profiles)."""
    return Qos(
        QosHistory.KEEP_LAST, depth,
        QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
        QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
        _QOS_ZERO_TIME, _QOS_ZERO_TIME, QosLiveliness.AUTOMATIC, _QOS_ZERO_TIME, False,
    )


def qos_is_reliable(profiles: Sequence[Qos]) -> bool:
    return bool(profiles) and all(p.reliability == QosReliability.RELIABLE for p in profiles)


def qos_is_transient_local(profiles: Sequence[Qos]) -> bool:
    return bool(profiles) and all(p.durability == QosDurability.TRANSIENT_LOCAL for p in profiles)


# --- writing -------------------------------------------------------------------------------------

class BagWriter:
    """Writes CDR messages to a new rosbag2 bag. Use as a context manager; `close()` completes the bag.

    >>> with BagWriter("runs/demo_000") as bag:
    ...     bag.add_topic("/keypoints", "visirl_msgs/msg/Keypoints")
    ...     bag.write("/keypoints", stamp_ns, cdr_bytes)
    """

    def __init__(self, path: str | os.PathLike, storage: str = "mcap"):
        self.path = Path(path)
        if storage not in STORAGES:
            raise BagError(f"{self.path}: unknown storage '{storage}' (choose {', '.join(STORAGES)})")
        if self.path.exists():
            raise BagError(f"{self.path}: already exists; choose a new output folder")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._store = workspace_typestore()
        self._writer = Writer(self.path, version=9, storage_plugin=STORAGES[storage])
        try:
            self._writer.open()
        except Exception as exc:  # rosbags raises several types; the user needs the path and reason
            raise BagError(f"{self.path}: cannot create bag: {exc}") from None
        self._connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}

    def add_topic(self, topic: str, type_name: str, qos_profiles: Sequence[Qos] = ()) -> None:
        """Declare a topic before writing to it (idempotent for the same type)."""
        if topic in self._connections:
            return
        ensure_type(self._store, type_name)
        self._connections[topic] = self._writer.add_connection(
            topic, type_name, typestore=self._store, offered_qos_profiles=list(qos_profiles) or [make_qos()],
        )
        self.counts[topic] = 0

    def has_topic(self, topic: str) -> bool:
        return topic in self._connections

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Append one message: `data` is the CDR bytes rclpy serialises; `timestamp_ns` is receive time."""
        self._writer.write(self._connections[topic], int(timestamp_ns), data)
        self.counts[topic] += 1

    def close(self) -> None:
        """Flush and write metadata.yaml; safe to call twice."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --- reading -------------------------------------------------------------------------------------

@dataclass
class TopicInfo:
    name: str
    type: str
    count: int
    qos: list


@dataclass
class BagMessage:
    topic: str
    type: str
    timestamp_ns: int
    data: bytes


class BagReader:
    """Reads a rosbag2 bag folder; `BagError` (one line, naming the path) for anything that is not one."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"{self.path}: no such bag folder")
        if not self.path.is_dir() or not (self.path / "metadata.yaml").is_file():
            raise BagError(f"{self.path}: not a rosbag2 bag (no metadata.yaml)")
        try:
            meta = yaml.safe_load((self.path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
            self._files = [self.path / f for f in meta.get("relative_file_paths", [])]
            self._storage = str(meta.get("storage_identifier", ""))
        except Exception as exc:
            raise BagError(f"{self.path}: metadata.yaml is not rosbag2 metadata: {_one_line(exc)}") from None
        missing = [f.name for f in self._files if not f.is_file()]
        if missing:
            raise BagError(f"{self.path}: storage file(s) missing: {', '.join(missing)}")
        try:
            self._reader = Reader(self.path)
            self._reader.open()
        except Exception as exc:
            raise BagError(f"{self.path}: cannot open bag: {_one_line(exc)}") from None

    def close(self) -> None:
        self._reader.close()

    def __enter__(self) -> "BagReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def storage(self) -> str:
        """'mcap' or 'sqlite3' (metadata's storage_identifier)."""
        return self._storage

    @property
    def files(self) -> list[Path]:
        """The storage files of the bag (metadata's relative_file_paths, made absolute)."""
        return list(self._files)

    @property
    def message_count(self) -> int:
        return int(self._reader.message_count)

    @property
    def start_ns(self) -> int:
        return int(self._reader.start_time) if self.message_count else 0

    @property
    def end_ns(self) -> int:
        """Timestamp of the last message (rosbags' end_time is one past it)."""
        return int(self._reader.end_time) - 1 if self.message_count else 0

    @property
    def duration_ns(self) -> int:
        """Last minus first message timestamp, as ros2 bag info reports it."""
        return self.end_ns - self.start_ns

    def topics(self) -> dict[str, TopicInfo]:
        out: dict[str, TopicInfo] = {}
        for conn in self._reader.connections:
            info = out.get(conn.topic)
            qos = list(getattr(conn.ext, "offered_qos_profiles", []) or [])
            if info is None:
                out[conn.topic] = TopicInfo(conn.topic, conn.msgtype, int(conn.msgcount), qos)
            else:
                info.count += int(conn.msgcount)
        return out

    def messages(self, topics: Sequence[str] | None = None) -> Iterator[BagMessage]:
        """Messages in timestamp order, optionally only of `topics`."""
        conns = [c for c in self._reader.connections if topics is None or c.topic in topics]
        try:
            for conn, timestamp, data in self._reader.messages(connections=conns):
                yield BagMessage(conn.topic, conn.msgtype, int(timestamp), bytes(data))
        except BagError:
            raise
        except Exception as exc:
            raise BagError(f"{self.path}: cannot read messages: {_one_line(exc)}") from None

    def verify(self) -> int:
        """Read every message once (detects truncated or corrupt files); returns the count read."""
        n = sum(1 for _ in self.messages())
        if n != self.message_count:
            raise BagError(f"{self.path}: metadata says {self.message_count} messages, {n} readable")
        return n


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__
