"""A known, linear stand-in for the learned dynamics (tests and examples): same interface as DynamicsModel.

z_t+1 = z_t + du_t B (px; intensities stay), q_t+1 = q_t + du_t (both fingers follow the finger command).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class LinearDynamicsConfig:
    num_keypoints: int = 3
    image_size: int = 64


class LinearDynamics:
    def __init__(self, num_keypoints: int = 3, seed: int = 0, scale: float = 20.0, dtype=torch.float32):
        g = torch.Generator().manual_seed(seed)
        self.cfg = LinearDynamicsConfig(num_keypoints)
        self.B = (torch.randn(8, num_keypoints * 3, generator=g) * scale).to(dtype)
        self.B[:, 2::3] = 0

    def rollout(self, z0, q0, q_prev0, du):
        k = self.cfg.num_keypoints
        zs, qs = [z0], [q0]
        for t in range(du.shape[1]):
            zs.append(zs[-1] + (du[:, t] @ self.B.to(du.dtype)).reshape(-1, k, 3))
            qs.append(qs[-1] + torch.cat([du[:, t], du[:, t, 7:]], -1))
        return torch.stack(zs, 1), torch.stack(qs, 1)
