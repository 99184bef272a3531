"""The parameter files in visirl_bringup/config stay in step with what they configure."""


def test_the_params_file_names_only_declared_parameters():
    """config/planner.yaml stays in step with the nodes' parameters (mpc_node and trainer_node)."""
    from pathlib import Path

    import yaml

    from visirl_planner.config import MpcConfig
    from visirl_learning.config import IrlConfig

    data = yaml.safe_load((Path(__file__).resolve().parents[1] / "config" / "planner.yaml").read_text())
    mpc_extra = {"dynamics", "cost", "cost_checkpoint", "goal", "goal_mode", "rate_hz", "stale_after", "threads",
                 "step_mode", "control_per_step"}
    trainer_extra = {"demos", "held_out", "calibration", "keypoints", "dynamics", "output", "exit_when_done"}
    assert set(data["mpc_node"]["ros__parameters"]) <= set(MpcConfig.__dataclass_fields__) | mpc_extra
    assert set(data["trainer_node"]["ros__parameters"]) <= set(IrlConfig.__dataclass_fields__) | trainer_extra
