"""The machine a result ran on, in one line (for reports): CPU model, cores, bfloat16 matrix instructions."""

from __future__ import annotations

import os
import platform
from pathlib import Path

from visirl_compute.precision import BF16_FLAGS, cpu_flags


def machine_summary() -> str:
    """CPU model, cores, and whether it has bfloat16 matrix instructions (with keypoint precision auto the
    detector trains in bf16 there, in fp32 elsewhere: its numerics depend on it)."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    bf16 = [f for f in BF16_FLAGS if f in cpu_flags()]
    if bf16:
        return f"{model}, {os.cpu_count()} cores, bfloat16 instructions ({', '.join(bf16)}: precision auto trains the detector in bf16)"
    return f"{model}, {os.cpu_count()} cores, no AMX / AVX512-BF16 (precision auto trains the detector in fp32)"
