"""The ROS 2 environment every visirl process runs in (no rclpy import here).

Network rule: DDS discovery never leaves the machine. `apply_network_defaults()` is called by every
visirl entry point that starts rclpy (nodes, CLI tools, test fixtures) *before* `rclpy.init`, so the
rule holds even for a node started from a plain sourced shell rather than through `./visirl`.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import sys
import tempfile
from pathlib import Path
from typing import Iterable, Iterator, MutableMapping

DISCOVERY_RANGE_VAR = "ROS_AUTOMATIC_DISCOVERY_RANGE"
DOMAIN_ID_VAR = "ROS_DOMAIN_ID"
#: Discovery ranges that keep DDS traffic on this machine.
LOCAL_RANGES = ("LOCALHOST", "OFF")
#: ROS_DOMAIN_ID values that are safe on Linux for Fast DDS's port mapping (0-101; 0 is the common default).
DOMAIN_ID_RANGE = range(1, 102)


def apply_network_defaults(environ: MutableMapping[str, str] | None = None) -> None:
    """Force a local discovery range and make sure a domain id is set.

    A range other than LOCALHOST or OFF (e.g. SUBNET) is replaced by LOCALHOST with a warning: the
    project must never send discovery traffic off the machine. A missing ROS_DOMAIN_ID is derived
    from the checkout (VISIRL_ROOT) so that processes of one checkout find each other.
    """
    env = os.environ if environ is None else environ
    current = env.get(DISCOVERY_RANGE_VAR, "")
    if current not in LOCAL_RANGES:
        if current:
            print(
                f"visirl: {DISCOVERY_RANGE_VAR}={current} would let DDS traffic leave the machine; "
                "using LOCALHOST",
                file=sys.stderr,
            )
        env[DISCOVERY_RANGE_VAR] = "LOCALHOST"
    if not env.get(DOMAIN_ID_VAR):
        env[DOMAIN_ID_VAR] = str(checkout_domain_id(env.get("VISIRL_ROOT", os.getcwd())))


def checkout_domain_id(root: str) -> int:
    """The default domain id of a checkout: stable for one path, different between checkouts.

    Must agree with the `./visirl` script, which computes the same value in bash.
    """
    digest = hashlib.sha1(root.encode()).hexdigest()
    return int(digest[:6], 16) % 100 + 1


#: Lock files of the domain ids visirl processes on this machine hold (one per id, `domain_<id>.lock`).
CLAIMS_DIR = Path(tempfile.gettempdir()) / "visirl_ros_domains"
_claims: dict[int, int] = {}  # domain id -> the descriptor that holds its lock, in this process


def claim_domain_id(avoid: Iterable[int] = (), start: int | None = None) -> int:
    """A domain id no other visirl process on this machine holds, held by this process until
    `release_domain_id` or its exit (an exclusive flock on a file in CLAIMS_DIR: the kernel lets go of a
    killed process's claims). Two test workers, a recording session and an evaluation's graph started at
    the same time get different domains, so their nodes never see each other.

    Skipped as well: `avoid`, the domain of the environment (ROS_DOMAIN_ID) and the checkout's default
    (a live graph started by `./visirl live` claims nothing). The search starts at `start` (default: derived
    from the pid). RuntimeError when every id is held."""
    ids = list(DOMAIN_ID_RANGE)
    skip = {*avoid, checkout_domain_id(os.environ.get("VISIRL_ROOT", os.getcwd()))}
    if os.environ.get(DOMAIN_ID_VAR, "").isdigit():
        skip.add(int(os.environ[DOMAIN_ID_VAR]))
    first = ids.index(start) if start in ids else os.getpid() % len(ids)
    _claims_dir()
    for k in range(len(ids)):
        domain = ids[(first + k) % len(ids)]
        if domain in skip or domain in _claims:
            continue
        try:
            fd = os.open(CLAIMS_DIR / f"domain_{domain}.lock", os.O_RDONLY | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError:  # another user's file we may not open: treat the id as held
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        _claims[domain] = fd
        return domain
    raise RuntimeError(f"every ROS domain id in {ids[0]}..{ids[-1]} is held by another visirl process "
                       f"(lock files in {CLAIMS_DIR})")


def release_domain_id(domain: int) -> None:
    """Let go of a domain id `claim_domain_id` returned (nothing if this process does not hold it)."""
    fd = _claims.pop(int(domain), None)
    if fd is not None:
        os.close(fd)


@contextlib.contextmanager
def claimed_domain(avoid: Iterable[int] = ()) -> Iterator[int]:
    """`claim_domain_id` for the length of a with block: a recording session's or an evaluation's graph."""
    domain = claim_domain_id(avoid)
    try:
        yield domain
    finally:
        release_domain_id(domain)


def _claims_dir() -> None:
    """CLAIMS_DIR, writable by every user (sticky, like /tmp itself) so that their processes see each other's."""
    try:
        CLAIMS_DIR.mkdir(exist_ok=True)
        if CLAIMS_DIR.stat().st_uid == os.getuid():
            CLAIMS_DIR.chmod(0o1777)
    except OSError as e:
        raise RuntimeError(f"cannot create the ROS domain lock folder {CLAIMS_DIR}: {e}") from None
