"""agent_node in-process on an untrained agent: a lockstep simulator's steps in, the in-process decisions, ramped,
out; malformed steps dropped."""

from pathlib import Path

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from visirl_compute.configs import to_dict
from visirl_description.panda import COMMAND_LOWER, COMMAND_UPPER, JOINT_NAMES
from visirl_description.actions import ActionConfig, ActionSpace
from visirl_learning.agent_env import observer_from_meta
from visirl_learning.agent_node import AgentNode
from visirl_learning.airl import AirlConfig, Run, load_airl, save_airl
from visirl_learning.discriminator import Discriminator, DiscriminatorConfig
from visirl_learning.tdmpc import TdmpcAgent, TdmpcConfig
from visirl_msgs.msg import EpisodeStatus, Keypoints
from visirl_description.actions import CommandRamp
from visirl_ros.convert import arrays_to_joint_state, keypoints_to_msg

K, SIZE = 4, 64
HOME = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785, 0.04, 0.04])
AGENT = TdmpcConfig(latent_dim=16, enc_dim=32, mlp_dim=64, num_samples=64, num_pi_trajs=8, num_elites=16,
                    iterations=2, q_warmup=0)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("agent") / "airl.safetensors"
    meta = {"num_keypoints": K, "image_size": SIZE, "views": 1}
    obs_dim = observer_from_meta(meta, ActionSpace(), K, SIZE, 1).dim
    agent, disc = TdmpcAgent(obs_dim, ActionSpace.dim, AGENT, seed=0), Discriminator(obs_dim, DiscriminatorConfig())
    configs = {"airl": to_dict(AirlConfig()), "agent": to_dict(AGENT), "discriminator": to_dict(DiscriminatorConfig()),
               "actions": to_dict(ActionConfig()), "obs_dim": obs_dim, "act_dim": ActionSpace.dim}
    save_airl(path, agent, disc, Run(), configs, meta)
    return path


def _steps(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    kps = [np.concatenate([rng.uniform(20, 40, (K, 2)), np.ones((K, 1))], 1) for _ in range(n)]
    qs = [HOME + np.concatenate([rng.normal(0, 0.02, 7), [0, 0]]) for _ in range(n)]
    return kps, qs


def _in_process(checkpoint: Path, kps, qs) -> list[np.ndarray]:
    """The commands of the same steps as the in-process evaluation makes them: decisions every 6, ramped."""
    agent, _disc, action_cfg, meta = load_airl(checkpoint)
    actions = ActionSpace(action_cfg)
    observer = observer_from_meta(meta["extra"], actions, K, SIZE, 1)
    agent.reset()
    observer.start(kps[0])
    ramp, q_decided, out = CommandRamp(6), qs[0], []
    ramp.reset(qs[0][:8])
    for step, (kp, q) in enumerate(zip(kps, qs)):
        if ramp.due(step):
            f = observer.features(kp, q, q_decided, step // 6)
            ramp.decide(actions.command(agent.plan(f, explore=False), q))
            q_decided = q
        out.append(ramp.command(step))
    return out


def test_agent_node_answers_every_step_with_the_in_process_commands(make_node, spin_until, checkpoint):
    node = make_node(cls=AgentNode, parameter_overrides=[Parameter("checkpoint", value=str(checkpoint))])
    probe = make_node("probe")
    got: list[np.ndarray] = []
    probe.create_subscription(Float64MultiArray, "/joint_commands", lambda m: got.append(np.array(m.data)), 10)
    pubs = [probe.create_publisher(t, name, 10) for t, name in
            ((Keypoints, "/keypoints"), (JointState, "/joint_states"), (EpisodeStatus, "/visirl/episode"))]
    assert spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs))
    kps, qs = _steps(8)
    bad = keypoints_to_msg(np.full((K, 3), np.nan), SIZE, SIZE)  # a malformed step: dropped, nothing sent
    for step in [None, *range(8)]:
        msgs = (bad if step is None else keypoints_to_msg(kps[step], SIZE, SIZE),
                arrays_to_joint_state(JOINT_NAMES, qs[0 if step is None else step]),
                EpisodeStatus(episode=2, seed=1, step=0 if step is None else step))
        for m in msgs:
            m.header.stamp = Time(sec=99 if step is None else 100 + step)
        for pub, m in zip(pubs, msgs):
            pub.publish(m)
        if step is not None:
            assert spin_until(lambda step=step: len(got) == step + 1), step
    assert node.plans == 2 and sum(node.bad.counts.values()) == 1
    np.testing.assert_allclose(np.array(got), np.array(_in_process(checkpoint, kps, qs)), atol=1e-6)
    assert np.all(np.array(got) >= COMMAND_LOWER - 1e-9) and np.all(np.array(got) <= COMMAND_UPPER + 1e-9)
