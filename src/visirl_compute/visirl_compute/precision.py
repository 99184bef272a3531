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
    return autocast_on(precision, None)


def is_device_name(name: str) -> bool:
    """'cpu', 'cuda' or 'cuda:N' (what the configs' device fields accept)."""
    return name == "cpu" or name == "cuda" or (name.startswith("cuda:") and name[5:].isdigit())


def resolve_device(name: str):
    """The torch.device of a configured device ('cpu', 'cuda', 'cuda:N'); a one-line ValueError when this
    torch or this machine has no such device (nothing in visirl needs a GPU)."""
    import torch

    if not is_device_name(name):
        raise ValueError(f"device must be cpu, cuda or cuda:N, got {name!r}")
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            build = "a CPU-only build" if torch.version.cuda is None else f"CUDA {torch.version.cuda}, no GPU visible"
            raise ValueError(f"device {name}: torch {torch.__version__} here is {build}; use --device cpu")
        index = int(name[5:]) if ":" in name else 0
        if index >= torch.cuda.device_count():
            raise ValueError(f"device {name}: only {torch.cuda.device_count()} GPU(s) visible")
    return torch.device(name)


def resolve_for(precision: str, device) -> str:
    """Like `resolve`, for a device: on a GPU 'auto' is bf16 where it supports bfloat16, else fp32."""
    if getattr(device, "type", "cpu") == "cuda" and precision == "auto":
        import torch

        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    return resolve(precision)


def autocast_on(precision: str, device):
    """`autocast` on the device's type."""
    import torch

    if precision == "bf16":
        return torch.autocast(getattr(device, "type", "cpu"), dtype=torch.bfloat16)
    return contextlib.nullcontext()
