"""Training precision: 'auto' follows the CPU's bfloat16 instructions; bf16 autocast keeps float32 weights."""

import pytest
import torch

from visirl_tools import precision as prec


def test_resolve_and_validation(monkeypatch):
    assert prec.resolve("fp32") == "fp32" and prec.resolve("bf16") == "bf16"
    monkeypatch.setattr(prec, "cpu_flags", lambda: {"avx2", "amx_bf16"})
    assert prec.resolve("auto") == "bf16"
    monkeypatch.setattr(prec, "cpu_flags", lambda: {"avx2", "avx512f"})
    assert prec.resolve("auto") == "fp32"  # emulated bfloat16 would be slower
    with pytest.raises(ValueError, match="precision must be one of"):
        prec.resolve("fp16")


def test_a_bf16_keypoint_step_keeps_float32_weights_and_is_close_to_fp32():
    from visirl_perception.config import KeypointConfig
    from visirl_perception.keypoint_net import Transporter

    cfg = KeypointConfig(num_keypoints=4, image_size=32, channels=8, feature_channels=8)
    x = torch.rand(2, 3, 32, 32, generator=torch.Generator().manual_seed(0))
    losses = {}
    for p in ("fp32", "bf16"):
        torch.manual_seed(0)
        model = Transporter(cfg).to(memory_format=torch.channels_last)
        with prec.autocast(p):
            loss, _ = model.loss(x.contiguous(memory_format=torch.channels_last), x.flip(0))
        loss.backward()
        assert all(q.dtype == torch.float32 and q.grad.dtype == torch.float32 for q in model.parameters())
        losses[p] = float(loss.detach())
    assert losses["bf16"] == pytest.approx(losses["fp32"], rel=0.05)


def test_devices_cpu_and_a_clear_error_without_a_gpu():
    assert prec.resolve_device("cpu") == torch.device("cpu")
    with pytest.raises(ValueError, match="device must be cpu, cuda or cuda:N"):
        prec.resolve_device("gpu0")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="use --device cpu"):
            prec.resolve_device("cuda")
    assert prec.resolve_for("auto", torch.device("cpu")) == prec.resolve("auto")
