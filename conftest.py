"""Root conftest: every test below this folder (tests/ and src/*/test/) gets the shared ROS fixtures.

They are defined in visirl_testing.fixtures (see tests/conftest.py for the list). The session fixtures of
data that takes a while to make live here (they need the stage packages, which visirl_testing sits below):

- `recorded_demos`: two demonstrations (seeds 40 and 41, 64 px, with the depth image) recorded once per session
  through the graph (sim_node and expert_node, as `./visirl demos --sim render_depth=true` records them):
  (folder, EpisodeRecords). Tests read it only.
"""

import pytest

pytest_plugins = ["visirl_testing.fixtures"]


@pytest.fixture(scope="session")
def recorded_demos(tmp_path_factory):
    from visirl_sim.record import record_episodes

    out = tmp_path_factory.mktemp("recorded") / "demos"
    records = record_episodes(out, 2, seed=40, image_size=64, kind="demo", progress=False,
                              sim={"render_depth": True})
    return out, records
