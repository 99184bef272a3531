"""Central finite differences against autograd, for tests of gradients through inner optimisations (IRL)."""

from __future__ import annotations

from typing import Callable

import numpy as np


def assert_gradient_matches_finite_differences(loss: Callable[[bool], "object"], param, points: int = 4,
                                               eps: float = 1e-6, tol: float = 1e-5) -> None:
    """loss(create_graph) -> scalar tensor; checks d loss / d param at `points` entries of `param` (spread over its
    flat index) against central differences: |fd - grad| <= tol * max(1, |fd|)."""
    import torch

    (grad,) = torch.autograd.grad(loss(True), param)
    flat = param.data.view(-1)
    for i in np.linspace(0, flat.numel() - 1, points).astype(int):
        old = flat[i].item()
        flat[i] = old + eps
        up = loss(False).item()
        flat[i] = old - eps
        down = loss(False).item()
        flat[i] = old
        fd = (up - down) / (2 * eps)
        assert abs(fd - grad.view(-1)[i].item()) <= tol * max(1.0, abs(fd)), (i, fd, grad.view(-1)[i].item())
