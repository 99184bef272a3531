"""rosbag2 bags (metadata.yaml version 9, MCAP or SQLite 3) through the rosbags library. No rclpy.

Messages go in and out as CDR bytes exactly as rclpy (de)serialises them; message definitions come
from the workspace's installed .msg files (any package on AMENT_PREFIX_PATH, ours included), so the
bags carry their schemas and tools without our code (rosbags, the mcap CLI, mcap-ros2-support) can read
them. Every failure to open or read a bag raises `BagError` with a one-line message naming the path.
"""

from __future__ import annotations

import os
import re
import time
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

    #: MCAP: a chunk is completed and written to disk at least this often (s), so a recorder killed with SIGKILL
    #: loses at most this much (plus what was in flight): `recover_bag` reads the bag up to its last chunk.
    FLUSH_EVERY_S = 0.5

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
        self._flushed_at = time.monotonic()

    def add_topic(self, topic: str, type_name: str, qos_profiles: Sequence[Qos] = ()) -> None:
        """Declare a topic before writing to it (idempotent for the same type)."""
        if topic in self._connections:
            return
        ensure_type(self._store, type_name)
        self._connections[topic] = self._writer.add_connection(
            topic, type_name, typestore=self._store, offered_qos_profiles=list(qos_profiles) or [make_qos()],
        )
        self.counts[topic] = 0

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Append one message: `data` is the CDR bytes rclpy serialises; `timestamp_ns` is receive time."""
        self._writer.write(self._connections[topic], int(timestamp_ns), data)
        self.counts[topic] += 1
        if time.monotonic() - self._flushed_at >= self.FLUSH_EVERY_S:
            self.flush()

    def flush(self) -> None:
        """MCAP: complete the pending chunk and hand it to the OS (rosbags otherwise writes a chunk per MiB, and
        only at close the summary and metadata.yaml), so that what was recorded survives a killed process."""
        self._flushed_at = time.monotonic()
        storage = getattr(self._writer, "storage", None)
        chunk = getattr(storage, "chunk", None)
        if chunk is not None and hasattr(storage, "close_chunk") and chunk.bio.tell():
            storage.close_chunk()
            storage.bio.flush()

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
            if self.path.is_dir() and list(self.path.glob("*.mcap")):
                raise BagError(f"{self.path}: no metadata.yaml: the recording did not finish (a killed recorder?); "
                               f"`./visirl bag reindex {self.path}` recovers what was written")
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


# --- recovery ------------------------------------------------------------------------------------

def recover_bag(path: str | os.PathLike) -> dict[str, int]:
    """Recover an MCAP bag whose recorder was killed (no summary, no metadata.yaml; `ros2 bag reindex`): every
    complete chunk of `path`/*.mcap is read (the schemas and channels travel in the chunks), the truncated tail is
    dropped, and the bag is rewritten complete in place (the broken file kept as *.mcap.broken). Returns the
    messages recovered per topic; BagError when there is nothing to recover from."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    path = Path(path)
    files = sorted(path.glob("*.mcap"))
    if not path.is_dir() or not files:
        raise BagError(f"{path}: no .mcap file to recover")
    if (path / "metadata.yaml").is_file():
        raise BagError(f"{path}: already complete (has metadata.yaml)")
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    messages: list[tuple[str, str, int, bytes]] = []
    for f in files:
        with open(f, "rb") as stream:
            try:
                for rec in StreamReader(stream, skip_magic=False, emit_chunks=False).records:
                    if isinstance(rec, Schema):
                        schemas[rec.id] = rec.name
                    elif isinstance(rec, Channel):
                        channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""))
                    elif isinstance(rec, Message) and rec.channel_id in channels:
                        topic, type_name = channels[rec.channel_id]
                        messages.append((topic, type_name, rec.log_time, bytes(rec.data)))
            except (McapError, EOFError, ValueError, struct_error()):
                pass  # the truncated tail: everything up to the last complete chunk is in `messages`
    if not channels:
        raise BagError(f"{path}: no complete chunk in {', '.join(f.name for f in files)}: nothing to recover")
    tmp = path.with_name(path.name + ".recovering")
    if tmp.exists():
        import shutil

        shutil.rmtree(tmp)
    with BagWriter(tmp, "mcap") as out:
        for topic, type_name in channels.values():
            out.add_topic(topic, type_name)
        for topic, _type, stamp, data in sorted(messages, key=lambda m: m[2]):
            out.write(topic, stamp, data)
        counts = dict(out.counts)
    for f in files:
        f.rename(f.with_name(f.name + ".broken"))
    for f in tmp.iterdir():
        f.rename(path / (path.name + ".mcap" if f.suffix == ".mcap" else f.name))
    tmp.rmdir()
    meta = path / "metadata.yaml"
    meta.write_text(meta.read_text().replace(f"{tmp.name}.mcap", f"{path.name}.mcap"))
    return counts


def struct_error():
    import struct

    return struct.error


def rename_bag(src: str | os.PathLike, dst: str | os.PathLike) -> None:
    """Move a closed rosbag2 folder to `dst`, its storage files and metadata.yaml renamed to match (rosbags
    names them after the folder), as if it had been written at `dst`."""
    src, dst = Path(src), Path(dst)
    if dst.exists():
        raise BagError(f"{dst}: already exists")
    meta = src / "metadata.yaml"
    if not meta.is_file():
        raise BagError(f"{src}: not a bag (no metadata.yaml)")
    text = meta.read_text()
    for f in sorted(src.iterdir()):
        if f.name.startswith(src.name) and f.name != "metadata.yaml":
            new = dst.name + f.name[len(src.name):]
            f.rename(src / new)
            text = text.replace(f.name, new)
    tmp = src / "metadata.yaml.tmp"
    tmp.write_text(text)
    os.replace(tmp, meta)
    src.rename(dst)
