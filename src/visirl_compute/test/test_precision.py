"""Training precision: 'auto' follows the CPU's bfloat16 instructions; devices: cpu, or a clear error."""

import pytest
import torch

from visirl_compute import precision as prec


def test_resolve_and_validation(monkeypatch):
    assert prec.resolve("fp32") == "fp32" and prec.resolve("bf16") == "bf16"
    monkeypatch.setattr(prec, "cpu_flags", lambda: {"avx2", "amx_bf16"})
    assert prec.resolve("auto") == "bf16"
    monkeypatch.setattr(prec, "cpu_flags", lambda: {"avx2", "avx512f"})
    assert prec.resolve("auto") == "fp32"  # emulated bfloat16 would be slower
    with pytest.raises(ValueError, match="precision must be one of"):
        prec.resolve("fp16")


def test_devices_cpu_and_a_clear_error_without_a_gpu():
    assert prec.resolve_device("cpu") == torch.device("cpu")
    with pytest.raises(ValueError, match="device must be cpu, cuda or cuda:N"):
        prec.resolve_device("gpu0")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="use --device cpu"):
            prec.resolve_device("cuda")
    assert prec.resolve_for("auto", torch.device("cpu")) == prec.resolve("auto")
