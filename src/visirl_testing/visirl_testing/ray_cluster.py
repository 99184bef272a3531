"""A Ray cluster started on the machine the way a researcher starts one (`ray start --head`), for the tests that
show a command without --ray-address never joins it."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path


@dataclass
class MachineHead:
    address: str
    """host:port of the head (127.0.0.1)."""
    temp: Path
    """Its RAY_TMPDIR: `ray/ray_current_cluster` (the record bare ray.init joins) and its session are there."""
    session: Path
    """The head's session folder."""

    @property
    def record(self) -> Path:
        return self.temp / "ray" / "ray_current_cluster"

    def drivers(self) -> list[str]:
        """The drivers that have connected to the head (each leaves a core-driver log in its session)."""
        return sorted(p.name for p in (self.session / "logs").glob("python-core-driver-*"))

    def kill(self) -> None:
        """Stop the head by its processes (`ray stop` would stop every Ray on the machine); its record stays."""
        for d in Path("/proc").iterdir():
            try:
                if d.name.isdigit() and str(self.temp).encode() in (d / "cmdline").read_bytes():
                    os.kill(int(d.name), signal.SIGKILL)
            except OSError:
                continue


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def machine_ray_head(monkeypatch):
    """`ray start --head` on 127.0.0.1 with RAY_TMPDIR (set for the test too, where bare ray.init looks) in a
    short temporary folder; yields a MachineHead, killed and removed afterwards. Without token authentication
    (RAY_AUTH_MODE=disabled: the local instances run without it, and a process keeps the mode of its first Ray)."""
    from visirl_compute.workers import LOCAL_AUTH_ENV, RAY_LOCAL_ENV

    temp = Path(tempfile.mkdtemp(prefix="vray"))  # short: Ray's socket paths must fit in 107 bytes
    monkeypatch.setenv("RAY_TMPDIR", str(temp))
    address = f"127.0.0.1:{free_port()}"
    env = {**os.environ, **RAY_LOCAL_ENV, **LOCAL_AUTH_ENV}
    started = subprocess.run(["ray", "start", "--head", "--node-ip-address=127.0.0.1", f"--port={address.split(':')[1]}",
                              "--num-cpus=2", "--include-dashboard=false", "--disable-usage-stats"],
                             env=env, capture_output=True, text=True, timeout=120, check=False)
    assert started.returncode == 0, started.stdout[-2000:] + started.stderr[-2000:]
    head = MachineHead(address, temp, next((temp / "ray").glob("session_2*")))
    try:
        yield head
    finally:
        head.kill()
        shutil.rmtree(temp, ignore_errors=True)
