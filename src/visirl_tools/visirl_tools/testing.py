"""pytest fixtures for visirl's ROS tests (used by tests/conftest.py and each package's test/conftest.py).

- Each test session gets its own ROS_DOMAIN_ID (and LOCALHOST discovery), set before any rclpy
  context exists, so a test run never sees a live graph or another test run.
- `ros_context`: a fresh `rclpy.Context` per test, shut down afterwards.
- `executor`: a SingleThreadedExecutor bound to that context; `make_node` builds nodes in it.
- `spin_until(predicate, timeout)`: spins that executor until the predicate holds or the deadline
  passes; never a fixed sleep.
- `ros_subprocess_env`: the environment for child processes (same domain, so they see the test's nodes).
"""

from __future__ import annotations

import json
import os
import struct
import sys
import threading
from typing import Callable

import pytest

from visirl_tools.rosnode import DEFAULT_TIMEOUT_S, spin_until  # noqa: F401  (re-exported)
from visirl_tools.ros_env import (DISCOVERY_RANGE_VAR, DOMAIN_ID_VAR, apply_network_defaults,
                                  checkout_domain_id, session_domain_id)

def pytest_configure(config) -> None:
    domain = os.environ.get("VISIRL_TEST_DOMAIN_ID")
    if not domain:
        value = session_domain_id()
        if value == checkout_domain_id(os.environ.get("VISIRL_ROOT", os.getcwd())):
            value = value % 100 + 1  # stay off the domain of the user's live graph
        domain = str(value)
    os.environ[DOMAIN_ID_VAR] = domain
    os.environ[DISCOVERY_RANGE_VAR] = "LOCALHOST"
    apply_network_defaults()


@pytest.fixture
def ros_context():
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx, domain_id=int(os.environ[DOMAIN_ID_VAR]))
    try:
        yield ctx
    finally:
        ctx.try_shutdown()


@pytest.fixture
def executor(ros_context):
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor(context=ros_context)
    try:
        yield ex
    finally:
        ex.shutdown()


@pytest.fixture
def make_node(ros_context, executor):
    """make_node(name, cls=None, **kwargs): a node in the test's context, added to its executor."""
    import rclpy
    from rclpy.node import Node

    nodes: list[Node] = []

    def factory(name: str = "test_node", cls: type | None = None, **kwargs) -> Node:
        if cls is None:
            node = rclpy.create_node(name, context=ros_context, **kwargs)
        else:
            node = cls(context=ros_context, **kwargs)
        executor.add_node(node)
        nodes.append(node)
        return node

    try:
        yield factory
    finally:
        for node in nodes:
            executor.remove_node(node)
            node.destroy_node()


@pytest.fixture(name="spin_until")
def spin_until_fixture(executor):
    """spin_until(predicate, timeout=10.0) on the test's executor."""

    def spin(predicate: Callable[[], bool], timeout: float = DEFAULT_TIMEOUT_S) -> bool:
        return spin_until(executor, predicate, timeout)

    return spin


@pytest.fixture
def ros_subprocess_env() -> dict[str, str]:
    """Environment for child processes: this session's domain, LOCALHOST discovery, unbuffered output."""
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def cli_command(*args: str) -> list[str]:
    """argv that runs `./visirl <args>`'s Python side in this interpreter (no bootstrap round trip)."""
    return [sys.executable, "-m", "visirl_bringup.cli", *args]


# --- a Foxglove WebSocket client (foxglove_bridge tests) -----------------------------------------

def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return value, i


def protobuf_fields(buf: bytes) -> dict[int, object]:
    """Top-level fields of a protobuf message: varints as int, length-delimited as bytes (enough for RawImage)."""
    out, i = {}, 0
    while i < len(buf):
        key, i = _varint(buf, i)
        field, wire = key >> 3, key & 7
        if wire == 0:
            out[field], i = _varint(buf, i)
        elif wire == 2:
            n, i = _varint(buf, i)
            out[field], i = buf[i:i + n], i + n
        elif wire == 5:  # fixed32 (RawImage's width, height, step)
            out[field], i = struct.unpack_from("<I", buf, i)[0], i + 4
        elif wire == 1:
            out[field], i = buf[i:i + 8], i + 8
        else:
            raise ValueError(f"wire type {wire}")
    return out


class FoxgloveClient:
    """A minimal Foxglove WebSocket protocol client (subprotocol foxglove.sdk.v1; foxglove.websocket.v1 before) in a
    thread."""

    def __init__(self, port: int):
        from websockets.sync.client import connect

        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
                          open_timeout=10).__enter__()
        self.channels: dict[str, dict] = {}
        self.messages: dict[int, list[tuple[int, bytes]]] = {}
        self.server_info: dict | None = None
        self._stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop:
            try:
                frame = self.ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except Exception:  # noqa: BLE001  (closed)
                return
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "serverInfo":
                    self.server_info = msg
                elif msg.get("op") == "advertise":
                    for ch in msg["channels"]:
                        self.channels[ch["topic"]] = ch
            elif frame[0] == 0x01:  # message data: opcode, subscription id, log time, payload
                sub, log_time = struct.unpack_from("<IQ", frame, 1)
                self.messages.setdefault(sub, []).append((log_time, bytes(frame[13:])))

    def subscribe(self, sub_id: int, topic: str) -> None:
        self.ws.send(json.dumps({"op": "subscribe",
                                 "subscriptions": [{"id": sub_id, "channelId": self.channels[topic]["id"]}]}))

    def close(self) -> None:
        self._stop = True
        self.ws.close()
        self.thread.join(timeout=2)




# --- SIGKILL a training and resume it ------------------------------------------------------------

def sigkill_during(test_file: str, function: str, checkpoint, settle: float = 0.3, timeout: float = 120.0) -> None:
    """Run `function(checkpoint)` of the test module `test_file` in a child process and SIGKILL it once it has
    written `checkpoint` (and `settle` s more, so that the kill lands between or during later checkpoint writes).
    AssertionError if the child finished or failed before it could be killed (the test would prove nothing)."""
    import signal
    import subprocess
    import time
    from pathlib import Path

    checkpoint = Path(checkpoint)
    code = (f"import importlib.util, sys\n"
            f"spec = importlib.util.spec_from_file_location('_killed', {str(test_file)!r})\n"
            f"mod = importlib.util.module_from_spec(spec); spec.loader.exec_module(mod)\n"
            f"mod.{function}({str(checkpoint)!r})\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + timeout
        while not checkpoint.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(settle)
        assert proc.poll() is None, f"the training ended before it was killed: {proc.stderr.read()[-2000:]}"
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def wait_for(predicate: Callable[[], bool], timeout: float = 10.0, step: float = 0.02) -> bool:
    """Poll `predicate` (no spinning: for what another thread fills, e.g. a WebSocket client) until it holds or
    `timeout` s pass; returns whether it held."""
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step)
    return False
