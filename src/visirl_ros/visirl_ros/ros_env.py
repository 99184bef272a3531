"""The ROS 2 environment every visirl process runs in (no rclpy import here).

Network rule: DDS discovery never leaves the machine. `apply_network_defaults()` is called by every
visirl entry point that starts rclpy (nodes, CLI tools, test fixtures) *before* `rclpy.init`, so the
rule holds even for a node started from a plain sourced shell rather than through `./visirl`.
"""

from __future__ import annotations

import hashlib
import os
import sys
from typing import MutableMapping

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


def session_domain_id(seed: int | None = None) -> int:
    """A domain id for one test session or benchmark run, so parallel runs do not see each other."""
    value = os.getpid() if seed is None else seed
    return value % 100 + 1
