"""trainer_node in-process: IRL from real demo bags, progress on /visirl/training_progress, stop and resume."""

from dataclasses import asdict

import shutil

import pytest
import torch
from rclpy.parameter import Parameter

from visirl_dynamics.config import DynamicsConfig
from visirl_dynamics.model import DynamicsModel
from visirl_dynamics.train import CHECKPOINT_KIND as DYN_KIND
from visirl_msgs.msg import TrainingProgress
from visirl_perception.keypoint_net import KeypointConfig, Transporter
from visirl_perception.train import CHECKPOINT_KIND as KP_KIND
from visirl_learning.trainer_node import TrainerNode
from visirl_compute.checkpoint import load_checkpoint, save_checkpoint

K = 4


@pytest.fixture(scope="module")
def files(tmp_path_factory, recorded_demos):
    d = tmp_path_factory.mktemp("trainer")
    shutil.copytree(recorded_demos[0], d / "demos")  # the session's demonstrations (a copy: loading adds a cache)
    torch.manual_seed(0)
    kcfg = KeypointConfig(num_keypoints=K, image_size=64, channels=8, feature_channels=8)
    save_checkpoint(d / "kp.safetensors", KP_KIND, Transporter(kcfg), {"model": asdict(kcfg), "train": {}}, 0)
    dyn = DynamicsModel(DynamicsConfig(num_keypoints=K, hidden=16, ensemble=1))
    save_checkpoint(d / "dyn.safetensors", DYN_KIND, dyn, {"model": asdict(dyn.cfg), "train": {}}, 0)
    return d


def _node(make_node, files, out, iterations):
    params = [Parameter("demos", value=[str(files / "demos")]), Parameter("keypoints", value=str(files / "kp.safetensors")),
              Parameter("dynamics", value=str(files / "dyn.safetensors")), Parameter("output", value=str(out)),
              Parameter("iterations", value=iterations), Parameter("checkpoint_every", value=10),
              Parameter("threads", value=1), Parameter("exit_when_done", value=False)]
    return make_node(cls=TrainerNode, parameter_overrides=params)


def test_trains_publishes_progress_and_writes_the_checkpoint(make_node, spin_until, files, tmp_path):
    probe = make_node("probe")
    got = []
    probe.create_subscription(TrainingProgress, "/visirl/training_progress", got.append, 100)
    node = _node(make_node, files, tmp_path / "w.safetensors", 30)
    assert spin_until(lambda: node.done.is_set() and len(got) >= 3, timeout=60)
    assert node.error is None, node.error
    assert got[-1].stage == "irl:weighted" and got[-1].total == 30 and got[-1].iteration == 30
    _, meta = load_checkpoint(tmp_path / "w.safetensors", "cost")
    assert meta["step"] == 30


def test_stop_checkpoints_and_a_restart_resumes(make_node, spin_until, files, tmp_path, executor):
    out = tmp_path / "r.safetensors"
    probe = make_node("probe")
    got = []
    probe.create_subscription(TrainingProgress, "/visirl/training_progress", got.append, 100)
    node = _node(make_node, files, out, 100000)
    assert spin_until(lambda: len(got) >= 2, timeout=60)
    executor.remove_node(node)
    node.destroy_node()  # stops the worker: it checkpoints where it is
    step = load_checkpoint(out, "cost")[1]["step"]
    assert 0 < step < 100000
    node2 = _node(make_node, files, out, step + 20)
    assert spin_until(lambda: node2.done.is_set(), timeout=60)
    assert node2.error is None and load_checkpoint(out, "cost")[1]["step"] == step + 20


def test_missing_inputs_are_clear_errors(make_node, files, tmp_path):
    with pytest.raises(ValueError, match="demos"):
        make_node(cls=TrainerNode, parameter_overrides=[Parameter("output", value=str(tmp_path / "x"))])
    with pytest.raises(ValueError, match="nope.safetensors"):
        make_node(cls=TrainerNode, parameter_overrides=[
            Parameter("demos", value=[str(files / "demos")]), Parameter("keypoints", value=str(files / "kp.safetensors")),
            Parameter("dynamics", value=str(tmp_path / "nope.safetensors")), Parameter("output", value=str(tmp_path / "x"))])


def test_airl_mode_trains_the_agent_and_publishes_progress(make_node, spin_until, files, tmp_path):
    from visirl_learning.airl import load_airl

    probe = make_node("probe")
    got = []
    probe.create_subscription(TrainingProgress, "/visirl/training_progress", got.append, 100)
    params = [Parameter("mode", value="airl"), Parameter("demos", value=[str(files / "demos")]),
              Parameter("keypoints", value=str(files / "kp.safetensors")), Parameter("output", value=str(tmp_path)),
              Parameter("minutes", value=0.0), Parameter("steps", value=40), Parameter("episode_steps", value=8),
              Parameter("seed_steps", value=16), Parameter("pretrain_iterations", value=5),
              Parameter("model_pretrain_iterations", value=2), Parameter("batch_size", value=16),
              Parameter("eval_episodes", value=0), Parameter("exit_when_done", value=False),
              Parameter("agent", value=["latent_dim=16", "enc_dim=16", "mlp_dim=16", "num_samples=16",
                                        "num_pi_trajs=4", "num_elites=4", "iterations=1"]),
              Parameter("observation", value=["cube=false", "keypoints=true", "joints=true",
                                                  "mirror=false"])]  # 2 demos: too few for the cube locator
    node = make_node(cls=TrainerNode, parameter_overrides=params)
    assert spin_until(lambda: node.done.is_set() and len(got) >= 1, timeout=120)
    assert node.error is None, node.error
    assert got[-1].stage == "airl:airl" and got[-1].iteration > 0
    _, _, _, meta = load_airl(tmp_path / "airl.safetensors")
    assert meta["step"] == 40 and meta["extra"]["num_keypoints"] == K


def test_an_unknown_mode_is_refused(make_node):
    with pytest.raises(ValueError, match="mode"):
        make_node(cls=TrainerNode, parameter_overrides=[Parameter("mode", value="gail")])
