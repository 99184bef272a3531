"""A toy world of 3D keypoints for tests of the points_frame costs and the end-effector MPC (no simulator).

K = 6 keypoints in m: 0 the cube, 1 the target, 2 a static background point, 3-5 the hand. `demos(n)` makes
demonstrations (the hand goes to the cube, the fingers close at GRASP, the cube is carried onto the target and let
go at RELEASE); `LinearPoints` is a known model of them under end-effector actions (DynamicsModel's interface).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

K = 6  # 0: the cube, 1: the target, 2: a static background point, 3-5: the hand
T = 30
GRASP, RELEASE = 12, 22


def demo(cube_xy, target_xy=(0.5, 0.0), rng=None):
    """A demonstration (T, K, 3) m and its joints (T, 9): the hand goes to the cube, closes, carries it onto the
    target and opens (the finger opening gives the landmarks)."""
    rng = rng or np.random.default_rng(0)
    cube = np.array([*cube_xy, 0.025])
    target = np.array([*target_xy, 0.1])
    home = np.array([0.3, 0.0, 0.4])
    hand_offsets = np.array([[0.0, 0.0, 0.02], [0.0, 0.03, 0.05], [0.0, -0.03, 0.05]])
    z = np.zeros((T, K, 3))
    o = np.full(T, 0.08)
    for t in range(T):
        if t <= GRASP:
            hand = home + (cube - home) * t / GRASP
            c = cube
        elif t <= RELEASE:
            c = cube + (target + [0, 0, 0.05] - cube) * (t - GRASP) / (RELEASE - GRASP)
            hand = c
        else:
            c = target + [0, 0, 0.05]
            hand = c + [0, 0, 0.01 * (t - RELEASE)]
        z[t, 0] = c
        z[t, 1] = target
        z[t, 2] = (0.9, 0.5, 0.0)
        z[t, 3:] = hand + hand_offsets
        if GRASP < t <= RELEASE:
            o[t] = 0.05
    q = np.zeros((T, 9))
    q[:, 7] = q[:, 8] = o / 2
    return z + rng.normal(0, 1e-4, z.shape), q


def demos(n=6, target_xy=(0.5, 0.0)):
    rng = np.random.default_rng(1)
    out = [demo(rng.uniform([0.35, -0.2], [0.65, 0.2]), target_xy, rng) for _ in range(n)]
    return (torch.as_tensor(np.stack([z for z, _ in out]), dtype=torch.float32),
            torch.as_tensor(np.stack([q for _, q in out]), dtype=torch.float32))


@dataclass
class PointsConfig:
    num_keypoints: int = K
    image_size: int = 96
    state: str = "points"
    actions: str = "cartesian"


class LinearPoints:
    """3D keypoints under end-effector actions: the hand keypoints (3-5) move by a[:3] x 8 cm, the cube with
    them once the fingers are closed; the fingers follow a[4]."""

    cfg = PointsConfig()
    action_dim = 5

    def rollout(self, z0, q0, q_prev0, a):
        zs, qs = [z0], [q0]
        for t in range(a.shape[1]):
            z = zs[-1].clone()
            step = 0.08 * a[:, t, :3]
            z[:, 3:] = z[:, 3:] + step[:, None]
            held = (qs[-1][:, 7] + qs[-1][:, 8] < 0.06).to(z.dtype)[:, None]
            z[:, 0] = z[:, 0] + held * step
            q = qs[-1].clone()
            q[:, 7] = q[:, 8] = (a[:, t, 4] + 1) / 2 * 0.04
            zs.append(z)
            qs.append(q)
        return torch.stack(zs, 1), torch.stack(qs, 1)
