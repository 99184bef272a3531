"""The keypoint autoencoder under bfloat16 autocast: float32 weights and gradients, a loss close to float32's."""

import pytest
import torch

from visirl_compute import precision as prec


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
