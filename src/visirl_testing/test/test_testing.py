"""The test support itself: the linear stand-in follows its documented law, spin_for runs callbacks for the whole
window, and the SIGKILL harness refuses a run that ended before it could be killed."""

import time

import pytest
import torch

from visirl_testing.linear_dynamics import LinearDynamics
from visirl_testing.processes import sigkill_during


def test_linear_dynamics_follows_its_law():
    dyn = LinearDynamics(num_keypoints=2, seed=3)
    z0, q0 = torch.rand(4, 2, 3), torch.rand(4, 9)
    du = torch.randn(4, 5, 8)
    z, q = dyn.rollout(z0, q0, q0, du)
    assert z.shape == (4, 6, 2, 3) and q.shape == (4, 6, 9)
    torch.testing.assert_close(z[:, 1], z0 + (du[:, 0] @ dyn.B).reshape(4, 2, 3))
    torch.testing.assert_close(z[:, -1, :, 2], z0[:, :, 2])  # intensities stay
    torch.testing.assert_close(q[:, -1, :8], q0[:, :8] + du.sum(1))
    torch.testing.assert_close(q[:, -1, 8], q0[:, 8] + du[:, :, 7].sum(1))  # both fingers follow the command
    assert torch.equal(LinearDynamics(2, seed=3).B, dyn.B)


def test_spin_for_runs_callbacks_for_the_whole_window(make_node, spin_for):
    node = make_node("spin_for_probe")
    ticks: list[float] = []
    node.create_timer(0.02, lambda: ticks.append(time.monotonic()))
    t0 = time.monotonic()
    spin_for(0.5)
    assert time.monotonic() - t0 >= 0.5
    assert ticks and ticks[-1] - t0 > 0.25, ticks  # callbacks ran late in the window, not only at its start


def _ends_at_once(path) -> None:
    pass


def test_sigkill_during_refuses_a_run_that_ended_before_the_kill(tmp_path):
    with pytest.raises(AssertionError, match="ended before it was killed"):
        sigkill_during(__file__, "_ends_at_once", tmp_path / "never.safetensors", timeout=60)
