"""The main job with two cameras side by side, on the smoke config (a module of its own: it shares nothing
with test_pipeline.py's run, so a parallel test run may place it on another worker)."""

import pytest
import yaml

from visirl_bringup.pipeline import CONFIG_DIR, load_pipeline_config, run_pipeline


@pytest.mark.slow
def test_two_camera_pipeline_runs_through_to_the_evaluations(tmp_path):
    """camera_views 2: side-by-side images from recording to evaluation; K counts both views' keypoints."""
    from visirl_perception.train import load_detector

    # No airl stage: the agent's two-view features have a unit test (test_airl.py); no points chain (its one
    # RGB-D camera does not depend on camera_views: test_pipeline.py).
    cfg = load_pipeline_config(CONFIG_DIR / "pipeline_smoke.yaml", camera_views=2, costs=("weighted",),
                               sim=("camera_fov_deg=40",), airl_minutes=0.0, points_costs=())
    report = run_pipeline(tmp_path, cfg, log=lambda _t: None)
    assert "| irl:weighted |" in report["table"] and "| expert | 1/1" in report["table"]
    det = load_detector(tmp_path / "models" / "keypoints.safetensors")
    assert (det.cfg.views, det.cfg.num_keypoints, det.cfg.keypoints_per_view) == (2, 4, 2)
    index = yaml.safe_load((tmp_path / "data" / "demos" / "episodes.yaml").read_text())
    assert index["sim"] == {"camera_fov_deg": 40.0, "camera_views": 2}
    # The detector keeps its cameras: whoever runs it renders the scenes it was trained on.
    from visirl_perception.train import sim_config_for

    sim = sim_config_for(det)
    assert (sim.camera_views, sim.camera_fov_deg, sim.image_size) == (2, 40.0, 64)
