"""A short demo recording through the live graph: bags readable without our code, loader, determinism."""

from pathlib import Path

import numpy as np
import pytest
import yaml
from ament_index_python.packages import get_package_share_directory

from visirl_sim.dataset import load_dataset, load_episode
from visirl_sim.record import record_episodes
from visirl_ros.bag import BagError


@pytest.fixture
def demos(recorded_demos):
    """The session's two demonstrations (seeds 40, 41; the root conftest.py records them once)."""
    return recorded_demos


def test_episodes_index(demos):
    out, records = demos
    index = yaml.safe_load((out / "episodes.yaml").read_text())
    assert [e["seed"] for e in index["episodes"]] == [40, 41]
    assert all(e["success"] for e in index["episodes"]) and all(r.success for r in records)
    assert sorted(p.name for p in out.iterdir()) == ["demo_000", "demo_001", "episodes.yaml"]


def test_bag_readable_by_rosbags_alone(demos):
    """Types registered from the installed .msg files, decoded by rosbags: no visirl code involved."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    out, records = demos
    store = get_typestore(Stores.ROS2_JAZZY)
    share = Path(get_package_share_directory("visirl_msgs")) / "msg"
    store.register({k: v for f in share.glob("*.msg") for k, v in
                    get_types_from_msg(f.read_text(), f"visirl_msgs/msg/{f.stem}").items()})
    with Reader(out / "demo_000") as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        last_status = None
        for conn, _t, data in reader.messages():
            if conn.topic == "/visirl/episode":
                last_status = store.deserialize_cdr(data, conn.msgtype)
            elif conn.topic == "/camera/image_raw" and conn.msgcount:
                img = store.deserialize_cdr(data, conn.msgtype)
                assert (img.encoding, img.width, img.height) == ("rgb8", 64, 64)
    steps = records[0].steps
    assert counts["/camera/image_raw"] == counts["/joint_states"] == counts["/visirl/privileged"] == steps + 1
    assert counts["/joint_commands"] == steps
    assert last_status.success and last_status.seed == 40 and last_status.step == steps


def test_loader_downsamples_to_5hz(demos):
    out, records = demos
    full = load_episode(out / "demo_000", rate_hz=None)
    low = load_episode(out / "demo_000", rate_hz=5)
    assert len(full) == records[0].steps + 1
    assert np.all(low.step % 6 == 0) and len(low) == len(full.step[::6])
    np.testing.assert_array_equal(low.images, full.images[::6])
    np.testing.assert_array_equal(low.joint_position, full.joint_position[::6])
    assert low.images.shape[1:] == (64, 64, 3) and low.action.shape == (len(low), 8)
    assert low.success and low.phase[-1] in ("settle", "done")
    # The action of a 5 Hz step is the command in force at the end of its 0.2 s.
    np.testing.assert_allclose(low.action[1], full.action[6 + 5], atol=0)
    episodes = load_dataset(out)
    assert [e.seed for e in episodes] == [40, 41]


def test_same_seed_same_demo_through_the_graph(demos, tmp_path):
    out, _ = demos
    again = tmp_path / "again"
    record_episodes(again, 1, seed=40, image_size=64, kind="demo", progress=False)
    a, b = load_episode(out / "demo_000", None), load_episode(again / "demo_000", None)
    np.testing.assert_array_equal(a.joint_position, b.joint_position)
    np.testing.assert_array_equal(a.images, b.images)


def test_the_depth_image_is_recorded_and_loaded_with_its_colour_image(demos):
    """The demos were recorded with render_depth: every step's depth image is in the bag, and the loader's
    first one is the depth the simulator renders for that scene; the bag's CameraInfo and /tf_static give the
    loader the scene camera's calibration (what lifts the depth pixels offline)."""
    from visirl_sim.config import SimConfig
    from visirl_sim.panda_env import PandaPickPlaceEnv

    out, records = demos
    ep = load_episode(out / "demo_000", rate_hz=5)
    assert ep.depth is not None and ep.depth.shape == (len(ep), 64, 64) and ep.depth.dtype == np.float32
    with PandaPickPlaceEnv(SimConfig(image_size=64, render_depth=True)) as env:
        first = env.reset(40).depth
    np.testing.assert_array_equal(ep.depth[0], first)
    assert not np.array_equal(ep.depth[0], ep.depth[-1])  # the arm moved
    truth = SimConfig(image_size=64).scene_camera().pinhole(64)
    np.testing.assert_allclose(ep.camera.k, truth.k, atol=1e-9)
    np.testing.assert_allclose(ep.camera.base_from_optical, truth.base_from_optical, atol=1e-6)


def test_loader_errors_name_the_folder(tmp_path):
    with pytest.raises(BagError, match="no such data folder"):
        load_dataset(tmp_path / "nope")
    with pytest.raises(BagError, match="episodes.yaml"):
        load_dataset(tmp_path)


def test_every_bag_has_one_message_per_step_on_every_per_step_topic(demos):
    """The recorder closes a bag only once it holds the whole episode (it once closed one while a lagging topic
    still had 62 messages to come, which then went into the next episode's bag)."""
    import collections

    from visirl_sim.record import LATCHED_TOPICS, PER_STEP_OPTIONAL, PER_STEP_TOPICS
    from visirl_ros.bag import BagReader

    out, records = demos
    for r in records:
        with BagReader(out / r.bag) as bag:
            counts = collections.Counter(m.topic for m in bag.messages())
        per_step = (*PER_STEP_TOPICS, *PER_STEP_OPTIONAL, "/visirl/expert_phase")  # recorded with the depth image
        assert {counts[t] for t in per_step} == {r.steps + 1}, counts
        assert {counts[t] for t in LATCHED_TOPICS} == {1}, counts  # the calibration, once at the start
        assert counts["/joint_commands"] == r.steps, counts
