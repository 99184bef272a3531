"""Training precision on this CPU: bfloat16 where the cores have bfloat16 matrix instructions.

With Intel AMX or AVX512-BF16, convolutions under `torch.autocast("cpu", torch.bfloat16)` in channels-last
layout run ~2.5x faster than float32 here (the keypoint autoencoder: 0.30 -> 0.12 s per step on 2 threads;
`./visirl bench precision`). The weights stay float32 (autocast casts the inputs of each convolution / matmul),
so a checkpoint is the same kind of file and runs in float32 for inference. Without such instructions
bfloat16 is emulated and slower, so "auto" then means float32.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

PRECISIONS = ("auto", "fp32", "bf16")
BF16_FLAGS = ("amx_bf16", "avx512_bf16")


def cpu_flags() -> set[str]:
    """The CPU's feature flags (Linux /proc/cpuinfo; empty elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def has_fast_bf16() -> bool:
    return any(f in cpu_flags() for f in BF16_FLAGS)


def resolve(precision: str) -> str:
    """'fp32' or 'bf16' for a configured precision ('auto': bf16 with AMX / AVX512-BF16, else fp32)."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if precision == "auto":
        return "bf16" if has_fast_bf16() else "fp32"
    return precision


def autocast(precision: str):
    """The context a forward pass runs in for a resolved precision."""
    import torch

    if precision == "bf16":
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return contextlib.nullcontext()
