"""A minimal Foxglove WebSocket client and protobuf field reader, for the foxglove_bridge's tests."""

from __future__ import annotations

import json
import struct
import threading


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
