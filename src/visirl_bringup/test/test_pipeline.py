"""The main job on a tiny config: every stage runs, the report has the table, a re-run skips what is done."""

import json
import os
import signal
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import yaml

from visirl_bringup.cli import main as cli_main
from visirl_bringup.pipeline import CONFIG_DIR, PipelineConfig, Runner, load_pipeline_config, run_pipeline
from visirl_learning.config import IMAGE_COSTS as LEARNABLE_COSTS  # the pipeline's (image keypoints)
from visirl_learning.config import POINTS_COSTS
from visirl_testing.processes import run_captured

# Every stage at toy sizes: config/pipeline_smoke.yaml (what `./visirl pipeline --config` reads).
TINY = asdict(load_pipeline_config(CONFIG_DIR / "pipeline_smoke.yaml"))


def _main(*argv) -> tuple[int, str]:
    """`./visirl ARGV` through main() in this process: (status, stdout + stderr)."""
    return run_captured(cli_main, *argv)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """One tiny pipeline run shared by this module's tests: (folder, report, log lines)."""
    out = tmp_path_factory.mktemp("tiny_pipeline")
    logs: list[str] = []
    report = run_pipeline(out, PipelineConfig(**TINY), log=logs.append)
    return out, report, logs


def _tensors_and_meta(path: Path):
    """A checkpoint's tensors and its metadata without the wall-clock fields."""
    from safetensors import safe_open
    from safetensors.numpy import load_file

    meta = json.loads(safe_open(str(path), "np").metadata()["visirl"])
    meta.get("extra", {}).get("record", {}).pop("seconds", None)
    return load_file(str(path)), meta


def _same_checkpoint(a: Path, b: Path) -> bool:
    """Same tensors, and the same metadata but for wall-clock fields (the AIRL run's metadata is its curves
    against wall-clock time: only its tensors are compared)."""
    (ta, ma), (tb, mb) = _tensors_and_meta(a), _tensors_and_meta(b)
    same_meta = ma == mb or a.name.startswith("airl")
    return same_meta and set(ta) == set(tb) and all(np.array_equal(ta[k], tb[k]) for k in ta)


def _episodes(path: Path) -> list[dict] | dict:
    """An evaluation's episodes without their plan times (an ablation's: per row)."""
    strip = lambda eps: [{k: v for k, v in e.items() if k != "plan_ms"} for e in eps]  # noqa: E731
    episodes = json.loads(path.read_text())["episodes"]
    return {row: strip(v) for row, v in episodes.items()} if isinstance(episodes, dict) else strip(episodes)


STEPS = ("--max-steps", str(TINY["eval_max_steps"]), "--seed", str(TINY["eval_seed"]))  # `eval` on the pipeline's
# episode length and scenes


# What the parallel test runs again on two workers: a recording, the chain from the images to an IRL policy, the
# AIRL agent, and evaluations that read them (the other stages stay cached: the same hashes). The baselines' stages
# (bc, replay, fm) run as the trainings above do; the serial run covers them.
AGAIN = ("demos", "keypoints", "dynamics", "irl_weighted", "airl", "eval_irl_weighted", "eval_airl", "eval_airl_prior")


def _ran(logs: list[str]) -> list[str]:
    return [t.split("]")[0][1:] for t in logs if t.endswith("running") or t.endswith("(resuming)")]


@pytest.mark.slow
@pytest.mark.timeout(600)  # it holds the module's tiny run (~200 s on a slow 2-core VM) when it runs first
def test_parallel_pipeline_gives_the_serial_models_and_table(tiny_run, tmp_path):
    """Stages on two Ray workers: the same models bit for bit (the wall-clock fields aside), the same episodes,
    the same table; then `eval` on two workers, one killed mid-run, gives the serial episodes."""
    import shutil

    from visirl_compute.workers import ray_session

    serial, report, _ = tiny_run
    run = tmp_path / "run"
    shutil.copytree(serial, run)
    for name in AGAIN:  # their records and everything they wrote: the stages start from nothing
        record = json.loads((run / "stages" / f"{name}.json").read_text())
        for o in record["outputs"]:
            (run / Path(o).relative_to(serial)).unlink()
        (run / "stages" / f"{name}.json").unlink()
    shutil.rmtree(run / "data" / "demos")
    for stem in ("keypoints", "dynamics", "irl_weighted", "airl", "airl_buffer"):
        (run / "models" / f"{stem}.safetensors").unlink(missing_ok=True)
    logs: list[str] = []
    with ray_session(None, 2):  # one Ray for the stages and the evaluations below
        _parallel_runs(serial, report, run, logs)


def _parallel_runs(serial: Path, report: dict, run: Path, logs: list[str]) -> None:
    from visirl_bringup.evaluate import evaluate
    from visirl_perception.train import load_detector, sim_config_for
    from visirl_compute.workers import PoolConfig

    parallel = run_pipeline(run, PipelineConfig(**TINY), log=logs.append, pool=PoolConfig(workers=2))
    assert sorted(_ran(logs)) == sorted(AGAIN)
    assert parallel["table"] == report["table"]
    names = sorted(p.name for p in (serial / "models").glob("*.safetensors"))
    assert len(names) >= 10 and names == sorted(p.name for p in (run / "models").glob("*.safetensors"))
    assert {"keypoints.safetensors", "dynamics.safetensors", "irl_weighted.safetensors", "bc.safetensors",
            "airl.safetensors"} <= set(names)
    differ = [n for n in names if not _same_checkpoint(serial / "models" / n, run / "models" / n)]
    assert not differ, differ
    for f in sorted((serial / "eval").glob("*.json")):
        assert _episodes(f) == _episodes(run / "eval" / f.name), f.name
    assert (run / "logs" / "keypoints.log").stat().st_size > 0  # each stage's output has a file
    stages = json.loads((run / "stages" / "irl_weighted.json").read_text())
    assert stages["cpus"] == 1 and "dynamics" in stages["deps"]

    models, demos = serial / "models", serial / "data" / "demos"
    sim = sim_config_for(load_detector(models / "keypoints.safetensors")).replace(max_steps=60)
    mpc = PipelineConfig().mpc_for("irl:weighted")
    seeds = range(20000, 20003)
    one, _, _ = evaluate("irl:weighted", models, demos, mpc, sim, seeds, PoolConfig(workers=1), progress=False)
    killed = []

    def kill_first(i, _result, pool):
        if not killed:
            pid = pool.pids()[0]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    two, _, _ = evaluate("irl:weighted", models, demos, mpc, sim, seeds, PoolConfig(workers=2), progress=False,
                         on_result=kill_first)
    assert killed and [r.seed for r in two] == list(seeds) and {r.steps for r in one} == {60}
    strip = lambda rs: [{k: v for k, v in r.__dict__.items() if k != "plan_ms"} for r in rs]  # noqa: E731
    assert strip(two) == strip(one)


@pytest.mark.slow
@pytest.mark.timeout(600)  # it holds the module's tiny run when it runs alone (-k)
def test_tiny_pipeline_runs_every_stage_then_caches(tiny_run):
    tmp_path, report, logs = tiny_run
    table = report["table"]
    for policy in ("expert", "bc", "replay", "fm", *(f"irl:{c}" for c in LEARNABLE_COSTS), "airl (its prior alone)",
                   "irl:task_frame@moved_target", "irl:task_frame@pushed_cube", *(f"irl:{c}" for c in POINTS_COSTS)):
        assert f"| {policy} |" in table
    # The tiny agent is inside its Q warm-up: the gate lets its prior act at every decision, and the report says
    # so; its row is then its prior's, episode for episode.
    assert "| airl (plan 0 % of " in table
    for row in ("trained", "untrained", "no_change", "shuffled", "no_keypoints"):  # the ablation table
        assert f"| {row} | " in table, row
    assert "Ablations of irl:points_frame_weighted" in table
    assert _episodes(tmp_path / "eval" / "airl.json") == _episodes(tmp_path / "eval" / "airl_prior.json")
    assert (tmp_path / "logs" / "keypoints.log").stat().st_size > 0  # a run in this process writes stage logs too
    assert "| expert | 1/1" in table  # the expert succeeds on the held-out scene
    assert (tmp_path / "report" / "README.md").read_text().count("|") > 20
    assert (tmp_path / "report" / "irl_loss.png").stat().st_size > 1000
    assert (tmp_path / "report" / "expert_rollout.gif").stat().st_size > 1000
    ran = _ran(logs)
    costs, points = len(LEARNABLE_COSTS), len(POINTS_COSTS)  # TINY learns every cost
    # 3 data + keypoints + dynamics + the irl costs + fm + bc + replay + airl + evaluations (expert, bc, replay, fm,
    # each cost, airl and its prior, task_frame on 2 more scene families) + live; the points chain: 3 data +
    # keypoints + dynamics + its costs + their evaluations
    assert len(ran) == 3 + 2 + costs + 4 + (4 + costs + 2 + 2) + 1 + (3 + 2 + 2 * points) + 1  # + the ablations
    _check_points_chain(tmp_path)
    moved = json.loads((tmp_path / "eval" / "irl_task_frame_moved_target.json").read_text())["episodes"][0]
    assert moved["target_xy"] != [0.5, 0.0]  # the moved-target row ran on moved-target scenes
    episodes = [json.loads(f.read_text())["episodes"][0] for f in (tmp_path / "eval").glob("*.json")
                if not f.name.startswith("ablate_")]
    assert max(e["steps"] for e in episodes) == TINY["eval_max_steps"]  # the pipeline's episode length
    assert (tmp_path / "report" / "airl_curves.png").stat().st_size > 1000
    # Nothing changed: everything is cached. One eval setting changed: only the evaluations would run again
    # (a dry run: it says so and writes nothing).
    logs = []
    run_pipeline(tmp_path, PipelineConfig(**TINY), log=logs.append)
    assert not _ran(logs)
    records = {f.name: f.read_bytes() for f in (tmp_path / "stages").iterdir()}
    plan = run_pipeline(tmp_path, PipelineConfig(**{**TINY, "eval_seed": 20001}), dry_run=True, log=lambda _t: None)
    assert sorted(plan["would_run"]) == sorted(
        ["eval_expert", "eval_bc", "eval_replay", "eval_fm", *(f"eval_irl_{c}" for c in LEARNABLE_COSTS), "eval_airl",
         "eval_airl_prior", "ablate_points_frame_weighted", "eval_irl_task_frame_moved_target", "eval_irl_task_frame_pushed_cube",
         *(f"eval_irl_{c}" for c in POINTS_COSTS)])
    assert len(plan["cached"]) == len(ran) - len(plan["would_run"])
    assert {f.name: f.read_bytes() for f in (tmp_path / "stages").iterdir()} == records
    plan = run_pipeline(tmp_path, PipelineConfig(**{**TINY, "eval_max_steps": 200}), dry_run=True, log=lambda _t: None)
    assert len(plan["would_run"]) == 4 + costs + 2 + 2 + points + 1
    assert all(n.startswith(("eval_", "ablate_")) for n in plan["would_run"])
    summary = json.loads((tmp_path / "eval" / "expert.json").read_text())["summary"]
    assert summary["episodes"] == 1


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_bench_decisions_times_both_chains_side_by_side(tiny_run, tmp_path):
    """bench decisions runs task_frame (the image chain's models) and a points cost (RUN/points, the RGB-D camera)
    on the same scene, one thread, and prints each one's decision times."""
    status, out = _main("bench", "decisions", "--run", str(tiny_run[0]), "--episodes", "1", "--max-steps", "30",
                        "--seed", "20000", "--json", str(tmp_path / "d.json"))
    assert status == 0, out
    rows = {r["policy"]: r for r in json.loads((tmp_path / "d.json").read_text())["rows"]}
    assert set(rows) == {"irl:task_frame", "irl:points_frame_weighted"}
    assert all(r["decisions"] >= 1 and r["p95_ms"] > 0 for r in rows.values())
    assert "p95_ratio" in rows["irl:points_frame_weighted"] and "irl:points_frame_weighted: p50" in out


def _check_points_chain(out: Path) -> None:
    """The points chain's own folder: RGB-D recordings with its camera, its detector (trained on that camera), a
    dynamics of 3D points under end-effector actions, its costs; its rows evaluated on its camera, with depth."""
    from visirl_dynamics.train import load_dynamics
    from visirl_perception.train import load_detector

    cfg = PipelineConfig(**TINY)
    models = out / "points" / "models"
    assert (out / "points" / "data" / "explore" / "episodes.yaml").is_file()
    detector = load_detector(models / "keypoints.safetensors")
    assert detector.cameras["camera_eye"] == list(cfg.points_sim_config().camera_eye)
    dyn = load_dynamics(models / "dynamics.safetensors")
    assert (dyn.cfg.state, dyn.cfg.actions) == ("points", "cartesian")
    assert all((models / f"irl_{c}.safetensors").is_file() for c in POINTS_COSTS)
    for c in POINTS_COSTS:  # each cost has its row
        summary = json.loads((out / "eval" / f"irl_{c}.json").read_text())["summary"]
        assert summary["policy"] == f"irl:{c}" and summary["episodes"] == 1


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_eval_through_ros_agrees_with_the_pipeline(tiny_run, ros_subprocess_env):
    _eval_ros_agrees(tiny_run[0], ros_subprocess_env)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_bench_irl_curve_on_the_pipeline_models(tiny_run, ros_subprocess_env):
    _bench_irl_curve_runs(tiny_run[0], ros_subprocess_env)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_airl_through_ros_and_bench(tiny_run, ros_subprocess_env):
    _airl_through_ros_and_bench(tiny_run[0], ros_subprocess_env)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_launch_runs_the_live_graph(tiny_run, ros_subprocess_env):
    _launch_runs_the_live_graph(tiny_run[0], ros_subprocess_env)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_launch_runs_a_points_policy_with_the_rgbd_camera(tiny_run, ros_subprocess_env, tmp_path):
    """policy:=irl:points_frame_weighted: the live files are written for it from RUN/points, the graph runs the
    RGB-D camera (depth:=true by itself) and its plans; asking for it without depth is a one-line error; the
    default policy again rewrites them for irl:task_frame."""
    import shutil

    from visirl_bringup.live_files import read_live_meta

    run = tmp_path / "run"  # a copy: the other launch test reads the pipeline's own live files
    shutil.copytree(tiny_run[0], run)
    text = _launch_runs_the_live_graph(run, ros_subprocess_env, "policy:=irl:points_frame_weighted",
                                       ready_also=("/camera/depth/image_raw",))
    assert "RGB-D camera: 3D keypoints" in text
    meta = read_live_meta(run)
    assert meta["policy"] == "irl:points_frame_weighted" and meta["depth"] is True
    assert meta["models"] == str((run / "points" / "models").resolve())
    status, out = _main("launch", f"run:={run}", "policy:=irl:points_frame_weighted", "depth:=false", "--duration", "1")
    assert status == 2 and "needs the RGB-D camera" in out and "Traceback" not in out
    from visirl_bringup.live import _live_overrides

    overrides = {"run": str(run)}
    _live_overrides(overrides, prepare=False)
    assert read_live_meta(run)["policy"] == "irl:task_frame" and "depth" not in overrides


def test_a_dry_run_of_a_new_folder_would_run_every_stage_and_writes_nothing(tmp_path):
    plan = run_pipeline(tmp_path / "new", PipelineConfig(), dry_run=True, log=lambda _t: None)
    assert plan["cached"] == [] and plan["would_run"][:4] == ["demos", "heldout_demos", "explore", "keypoints"]
    assert "eval_irl_task_frame_pushed_cube" in plan["would_run"] and "live" in plan["would_run"]
    assert not (tmp_path / "new").exists()
    with pytest.raises(ValueError, match="eval_max_steps"):
        PipelineConfig(eval_max_steps=0)


def test_the_yaml_file_holds_the_defaults():
    path = Path(__file__).resolve().parents[1] / "config" / "pipeline.yaml"
    values = yaml.safe_load(path.read_text())
    defaults = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(PipelineConfig()).items()}
    assert values == defaults


def test_the_two_camera_yaml_file_is_a_valid_config():
    from visirl_compute.configs import from_mapping

    path = Path(__file__).resolve().parents[1] / "config" / "pipeline_two_views.yaml"
    cfg = from_mapping(PipelineConfig, yaml.safe_load(path.read_text()))
    sim = cfg.sim_config()
    assert (cfg.camera_views, cfg.num_keypoints, sim.camera_views, sim.camera_fov_deg) == (2, 20, 2, 7.0)
    assert cfg.keypoint_config().heatmap_stride == 2


def test_the_points_chain_detector_has_one_camera_whatever_the_image_chain_has():
    cfg = PipelineConfig(keypoint_model=("heatmap_stride=2",), num_keypoints=20, camera_views=2)
    k = cfg.points_keypoint_config()
    assert (k.views, k.num_keypoints, k.heatmap_stride) == (1, 10, 2)
    assert cfg.points_sim_config().render_depth and cfg.points_sim_config().camera_views == 1
    with pytest.raises(ValueError, match="render_depth"):
        PipelineConfig(points_sim=("camera_fov_deg=40",))
    assert PipelineConfig(points_sim=("camera_fov_deg=40",), points_costs=()).points_costs == ()
    with pytest.raises(ValueError, match="points_costs"):
        PipelineConfig(points_costs=("weighted",))


def test_keypoint_model_fields_are_validated():
    cfg = PipelineConfig(keypoint_model=("heatmap_stride=2", "channels=16"), num_keypoints=20, camera_views=2)
    k = cfg.keypoint_config()
    assert (k.heatmap_stride, k.channels, k.num_keypoints, k.views) == (2, 16, 20, 2)
    for bad in (("heatmap_stride=3",), ("num_keypoints=8",), ("no_such_field=1",), ("channels",)):
        with pytest.raises(ValueError):
            PipelineConfig(keypoint_model=bad)


def _airl_through_ros_and_bench(out: Path, env: dict) -> None:
    """The airl agent in agent_node through the graph gives the in-process episode; bench airl reads the run."""
    import subprocess

    from visirl_testing.processes import cli_command

    res = subprocess.run(cli_command("eval", "--policy", "airl", "--ros", "--episodes", "1", *STEPS, "--models",
                                     str(out / "models"), "--demos", str(out / "data" / "demos"), "--json",
                                     str(out / "airl_ros.json")), env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    ros = json.loads((out / "airl_ros.json").read_text())["episodes"][0]
    local = json.loads((out / "eval" / "airl.json").read_text())["episodes"][0]
    assert (ros["seed"], ros["success"], ros["reason"]) == (local["seed"], local["success"], local["reason"])
    code, text = _main("eval", "--policy", "airl", "--episodes", "1", *STEPS, "--models", out / "models", "--demos",
                       out / "data" / "demos", "--airl-planner", "horizon=1", "num_samples=32", "--json",
                       out / "airl_h1.json")
    assert code == 0, text[-2000:]
    assert json.loads((out / "airl_h1.json").read_text())["summary"]["planner"] == {"horizon": 1, "num_samples": 32}
    code, text = _main("eval", "--policy", "bc", "--episodes", "1", "--models", out / "models", "--airl-planner",
                       "horizon=1")
    assert code == 1 and "airl policies only" in text and "Traceback" not in text
    code, text = _main("bench", "airl", "--run", out / "models" / "airl.json", "--decisions", "20", "--reward-on",
                       out / "models" / "airl.json", "--json", out / "bench_airl.json")
    assert code == 0, text[-2000:]
    (row,) = json.loads((out / "bench_airl.json").read_text())
    assert row["decisions"] == 24
    assert 0 < row["plan"]["p50_ms"] <= row["plan"]["p95_ms"] and row["update"]["median_ms"] > 0  # measured
    assert set(row["milestones"]) == {"50%", "80%", "90%", "best"}
    ra = row["reward_agreement"]
    assert ra["episodes"] == 2 and sum(v["transitions"] for v in ra["stages"].values()) == 24
    assert row["reward_agreement_on"]["spearman"] == ra["spearman"]  # the same buffer scored twice
    va = row["value_agreement"]
    assert va["episodes"] == 2 and va["decisions"] == 12
    # The bench's figures are those of the diagnostic on the run's agent and buffer, computed here again.
    from visirl_bringup.bench_airl import _load_buffer
    from visirl_learning.airl import load_airl
    from visirl_learning.diagnostics import value_agreement

    agent, disc, _actions, _meta = load_airl(out / "models" / "airl.safetensors")
    reward = json.loads((out / "models" / "airl.json").read_text())["config"]["airl"]["reward"]
    mine = value_agreement(agent, disc, _load_buffer(out / "models" / "airl"), reward)
    assert (va["decisions"], va["perturbed_higher"]) == (mine["decisions"], pytest.approx(mine["perturbed_higher"]))
    assert va["q_mean"] == pytest.approx(mine["q_mean"], abs=2e-3)  # both rounded to 3 decimals
    code, text = _main("bench", "airl", "--run", out / "models" / "airl.json", "--reward-on",
                       out / "models" / "nothing.json")
    assert code == 1 and "nothing_buffer.safetensors" in text and "Traceback" not in text


def _bench_irl_curve_runs(out: Path, env: dict) -> None:
    """`bench irl-curve` on the pipeline's models: one IRL run resumed from 1 to 2 iterations, evaluated at each."""
    code, text = _main("bench", "irl-curve", "--models", out / "models", "--demos", out / "data" / "demos",
                       "--held-out", out / "data" / "heldout_demos", "--cost", "weighted", "--at", "2", "1",
                       "--episodes", "1", "--workers", "1", "--out", out / "curve", "--json", out / "curve.json")
    assert code == 0, text[-2000:]
    rows = json.loads((out / "curve.json").read_text())
    assert [r["iterations"] for r in rows] == [1, 2] and all(r["episodes"] == 1 for r in rows)
    assert all(len(r["success_by_seed"]) == 1 and sum(r["success_by_seed"]) == r["successes"] for r in rows)
    assert all(r["held_out_loss"] >= 0 for r in rows), rows
    assert (out / "curve" / "irl_curve.png").stat().st_size > 1000
    assert "resuming" in text  # the second point continued the first run


def _eval_ros_agrees(out: Path, env: dict) -> None:
    """The learned models through the ROS graph (sim_node, keypoint_node, mpc_node as processes): the same
    episode as the pipeline's in-process evaluation, up to float rounding of a different thread count."""
    import subprocess

    from visirl_testing.processes import cli_command

    res = subprocess.run(cli_command("eval", "--policy", "irl:rbf", "--ros", "--episodes", "1", *STEPS, "--models",
                                     str(out / "models"), "--demos", str(out / "data" / "demos"), "--json",
                                     str(out / "ros.json")), env=env, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    ros = json.loads((out / "ros.json").read_text())["episodes"][0]
    local = json.loads((out / "eval" / "irl_rbf.json").read_text())["episodes"][0]
    assert (ros["seed"], ros["success"], ros["reason"]) == (local["seed"], local["success"], local["reason"])
    # A goal file from the whole demo folder: every demo, for mpc_node to start from the nearest.
    code, text = _main("goal", "--demo", out / "data" / "demos", "--keypoints",
                       out / "models" / "keypoints.safetensors", "--out", out / "goal.npz")
    assert code == 0, text[-2000:]
    from visirl_planner.goals import load_goal

    kp, size = load_goal(out / "goal.npz", expected_k=4)
    assert kp.shape[0] == 2 and kp.shape[2:] == (4, 3) and size == 64
    assert abs(ros["steps"] - local["steps"]) <= 6 and abs(ros["final_distance"] - local["final_distance"]) < 0.02
    # task_frame seeing at every step through the graph on a moved-target scene: sim_node renders the wrist
    # camera, mpc_node reads it with the keypoints, the target stands where the in-process episode had it
    res = subprocess.run(cli_command("eval", "--policy", "irl:task_frame", "--ros", "--scenes", "moved_target",
                                     "--episodes", "1", *STEPS, "--models", str(out / "models"), "--demos",
                                     str(out / "data" / "demos"), "--json", str(out / "ros_tf.json")), env=env,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    ros = json.loads((out / "ros_tf.json").read_text())
    local = json.loads((out / "eval" / "irl_task_frame_moved_target.json").read_text())["episodes"][0]
    assert ros["summary"]["scenes"] == "moved_target" and ros["episodes"][0]["target_xy"] == local["target_xy"]


def test_a_stage_resumes_when_interrupted_and_starts_afresh_when_its_settings_change(tmp_path):
    import pytest

    from visirl_bringup.pipeline import Runner

    ckpt = tmp_path / "model.ckpt"
    seen = []

    def train(fail=False):
        seen.append(ckpt.read_text() if ckpt.exists() else None)  # what the stage would resume from
        ckpt.write_text("step 5")
        if fail:
            raise KeyboardInterrupt
        (tmp_path / "done.json").write_text("{}")

    def run(config, **kw) -> bool:
        runner = Runner(tmp_path, PipelineConfig(**TINY), log=lambda _t: None)
        ran = runner.stage("keypoints", config, [], [tmp_path / "done.json"], lambda: train(**kw), checkpoints=(ckpt,))
        runner.execute()  # in this process, as a serial run does
        return ran

    assert run({"lr": 1}) and seen == [None]
    assert not run({"lr": 1})  # cached
    with pytest.raises(KeyboardInterrupt):
        run({"lr": 2}, fail=True)  # new settings: the old checkpoint is not resumed
    assert seen[-1] is None
    assert run({"lr": 2}) and seen[-1] == "step 5"  # the interrupted run with the same settings resumes


def test_stage_keys_follow_the_code_the_stage_runs(tmp_path, monkeypatch):
    """A change to a module a stage runs (or imports, directly or not) changes its key; other stages keep theirs."""
    import visirl_bringup.pipeline as pipeline
    from visirl_compute import code_version as cv

    base = {kind: cv.code_version(*mods) for kind, mods in pipeline.STAGE_CODE.items()}
    closure = cv.module_closure(*pipeline.STAGE_CODE["eval"])
    assert "visirl_planner.mpc" in closure and "visirl_sim.success" in closure  # imported on the way
    assert "visirl_planner.mpc" not in cv.module_closure(*pipeline.STAGE_CODE["keypoints"])
    real_read = Path.read_bytes
    mpc_file = closure["visirl_planner.mpc"]
    monkeypatch.setattr(Path, "read_bytes", lambda self: real_read(self) + (b"# fixed" if self == mpc_file else b""))
    after = {kind: cv.code_version(*mods) for kind, mods in pipeline.STAGE_CODE.items()}
    assert after["eval"] != base["eval"] and after["irl"] != base["irl"]
    assert after["keypoints"] == base["keypoints"] and after["record"] == base["record"]
    runner = Runner(tmp_path, PipelineConfig(**TINY), log=lambda _t: None)
    assert runner.code("eval_irl_task_frame") == after["eval"] and runner.code("heldout_demos") == after["record"]
    with pytest.raises(KeyError, match="STAGE_CODE"):
        runner.code("unknown")


# --- policies see only the observation ----------------------------------------------------------------------


class LeakError(AssertionError):
    pass


class SealedEnv:
    """A PandaPickPlaceEnv that raises on any access while a policy runs (`sealed`), and makes PyBullet itself
    raise then too, so a policy that kept a reference to the simulator, or queries PyBullet directly, fails."""

    def __init__(self, env):
        object.__setattr__(self, "_env", env)
        object.__setattr__(self, "_sealed", False)

    def __getattr__(self, name):
        if object.__getattribute__(self, "_sealed"):
            raise LeakError(f"a policy read the environment: .{name}")
        return getattr(object.__getattribute__(self, "_env"), name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        object.__getattribute__(self, "_env").close()

    def guard(self, policy):
        """The policy, with the environment and PyBullet sealed while its reset / act run."""
        import contextlib

        import pybullet

        sealed_env = self

        @contextlib.contextmanager
        def sealed():
            saved = {k: v for k, v in vars(pybullet).items() if callable(v) and not k.startswith("_")}

            def leak(name):
                def f(*a, **k):
                    raise LeakError(f"a policy called pybullet.{name}")
                return f

            object.__setattr__(sealed_env, "_sealed", True)
            for k in saved:
                setattr(pybullet, k, leak(k))
            try:
                yield
            finally:
                for k, v in saved.items():
                    setattr(pybullet, k, v)
                object.__setattr__(sealed_env, "_sealed", False)

        class Guarded(type(policy)):
            def __init__(self):  # noqa: D107  (wraps an existing policy)
                self.__dict__ = policy.__dict__

            def reset(self, obs):
                _check_observation(obs)
                with sealed():
                    return policy.reset(obs)

            def act(self, obs):
                _check_observation(obs)
                with sealed():
                    return policy.act(obs)

        return Guarded()


def _check_observation(obs) -> None:
    """What a policy is handed holds arrays and numbers only: no simulator inside (evaluation hands it a
    LazyObservation, whose images are rendered when first read; once rendered it lets go of the simulator)."""
    from visirl_sim.panda_env import LazyObservation, Observation

    assert type(obs) in (Observation, LazyObservation)
    assert obs.rgb is not None and obs.last_command.shape == (8,)
    fields = dict(vars(obs))
    if type(obs) is LazyObservation:
        assert fields.pop("_env") is None and isinstance(fields.pop("_token"), tuple)
        fields.update(fields.pop("_images"))
    for name, value in fields.items():
        assert value is None or isinstance(value, (np.ndarray, int)), f"observation field {name}: {type(value)}"


def _sealed_run(policy, sim, steps: int = 14):
    from visirl_bringup.evaluate import run_episodes
    from visirl_sim.panda_env import PandaPickPlaceEnv

    with SealedEnv(PandaPickPlaceEnv(sim)) as env:
        return run_episodes(env.guard(policy), [20000], sim, progress=False, env=env)


@pytest.mark.slow
def test_every_learned_policy_runs_on_the_observation_alone(tiny_run):
    """bc, replay, fm and every irl:<cost> for a few steps with the simulator sealed while they decide; the
    registry holds all of them, and the expert is the only privileged policy."""
    from visirl_bringup.policy_registry import ExpertPolicy, learned_policies, make_policy
    from visirl_planner.config import MpcConfig
    from visirl_planner.policy_interface import PrivilegedPolicy

    out, _report, _logs = tiny_run
    sim = PipelineConfig(**TINY).sim_config().replace(max_steps=14)
    names = [n for n in learned_policies() if not n.startswith("irl:points_frame")]  # 3D: the next test
    assert {"bc", "replay", "fm", "irl:weighted", "irl:time_dependent", "irl:rbf", "irl:relational",
            "irl:task_frame", "airl"} <= set(names)
    for name in names:
        policy = make_policy(name, out / "models", out / "data" / "demos", MpcConfig(iterations=2), sim)
        assert not isinstance(policy, PrivilegedPolicy), name
        (result,) = _sealed_run(policy, sim)
        assert result.steps == 14, name
    assert isinstance(ExpertPolicy(sim), PrivilegedPolicy)


@pytest.mark.slow
def test_the_points_frame_policies_run_on_the_observation_alone(tiny_run, recorded_demos, tmp_path):
    """irl:points_frame* (3D keypoints from the RGB-D camera, end-effector actions): a models folder with the
    tiny run's detector, a dynamics of 3D points under end-effector actions trained briefly on the recorded demos
    (they carry depth and calibration) and each cost as initialised; each runs with the simulator sealed, the
    depth image rendered for it."""
    import shutil

    from visirl_bringup.policy_registry import learned_policies, make_policy
    from visirl_dynamics.config import DynamicsConfig, TrainDynamicsConfig
    from visirl_dynamics.data import load_sequences, make_demo_batch
    from visirl_dynamics.train import load_dynamics, train_dynamics
    from visirl_learning.irl import IrlConfig, train_irl
    from visirl_planner.config import MpcConfig

    out, _report, _logs = tiny_run
    demos, _records = recorded_demos
    models = tmp_path / "models"
    models.mkdir()
    shutil.copy(out / "models" / "keypoints.safetensors", models / "keypoints.safetensors")
    seqs = load_sequences([demos], models / "keypoints.safetensors", all_phases=True, progress=False)
    k = seqs[0].z.shape[1]
    train_dynamics(seqs, models / "dynamics.safetensors",
                   DynamicsConfig(num_keypoints=k, image_size=64, state="points", actions="cartesian", hidden=16,
                                  ensemble=2),
                   TrainDynamicsConfig(iterations=5, batch_size=16, rollout_steps=2, checkpoint_every=5, threads=1),
                   progress=False)
    dynamics = load_dynamics(models / "dynamics.safetensors")
    batch = make_demo_batch(seqs, log=lambda _t: None, state="points")
    names = [n for n in learned_policies() if n.startswith("irl:points_frame")]
    assert set(names) == {"irl:points_frame", "irl:points_frame_weighted", "irl:points_frame_time_dependent"}
    sim = PipelineConfig(**TINY).sim_config().replace(max_steps=14)
    assert not sim.render_depth
    for name in names:
        cost = name.partition(":")[2]
        train_irl(dynamics, batch, models / f"irl_{cost}.safetensors", IrlConfig(cost=cost, iterations=0),
                  progress=False)
        policy = make_policy(name, models, demos, MpcConfig(iterations=2), sim)
        assert policy.needs_depth and policy.camera is not None
        (result,) = _sealed_run(policy, sim.replace(render_depth=True))
        assert result.steps == 14, name


@pytest.mark.slow
def test_a_planted_policy_that_reads_the_simulator_fails(tiny_run):
    from visirl_bringup.policy_registry import make_policy
    from visirl_planner.config import MpcConfig
    from visirl_planner.policy_interface import Policy

    out, _report, _logs = tiny_run
    sim = PipelineConfig(**TINY).sim_config().replace(max_steps=14)

    class Peeking(Policy):
        """Keeps the environment it was built with and reads the cube's pose (the old act(obs, env) habit)."""
        name = "peeking"
        env = None

        def act(self, obs):
            return None if self.env is None else self.env.privileged().small_cube_pose

    class Global(Policy):
        """Asks PyBullet directly for body 2's pose."""
        name = "global"

        def act(self, obs):
            import pybullet

            pybullet.getBasePositionAndOrientation(2, physicsClientId=0)

    from visirl_bringup.evaluate import run_episodes
    from visirl_sim.panda_env import PandaPickPlaceEnv

    with SealedEnv(PandaPickPlaceEnv(sim)) as env:
        peeking = Peeking()
        peeking.env = env
        with pytest.raises(LeakError, match="privileged"):
            run_episodes(env.guard(peeking), [20000], sim, progress=False, env=env)
    with pytest.raises(LeakError, match="pybullet.getBasePositionAndOrientation"):
        _sealed_run(Global(), sim)
    # the real policies pass the same harness (the MPC one is the most complex)
    assert _sealed_run(make_policy("irl:task_frame", out / "models", out / "data" / "demos",
                                   MpcConfig(iterations=2), sim), sim)[0].steps == 14


def _launch_runs_the_live_graph(run: Path, env, *extra: str, ready_also: tuple[str, ...] = ()) -> str:
    """`./visirl launch` with the pipeline's live files: the nodes come up with the trained models, the simulator
    runs episodes (fast mode, so the tiny models' episodes end by the step limit); once the first episode has
    started, Ctrl-C stops everything (status 130). Returns the launcher's output."""
    import queue
    import subprocess
    import threading
    import time

    from visirl_testing.processes import cli_command

    assert (run / "live" / "params.yaml").is_file() and (run / "live" / "goal.npz").is_file()
    proc = subprocess.Popen(cli_command("launch", f"run:={run}", "mode:=fast", "foxglove:=false", *extra), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: queue.Queue = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout], daemon=True)
    reader.start()
    ready = ("[sim_node-1] process started", "[keypoint_node-2] process started", "[mpc_node-3] process started",
             "sim_node: publishes", "mpc_node: publishes /joint_commands, /mpc/plan", "[launch] episode ",
             *ready_also)  # an episode's line: the monitor may join the graph after the first episode has ended
    out, deadline = [], time.monotonic() + 180
    try:
        while not all(any(r in x for x in out) for r in ready) and time.monotonic() < deadline:
            try:
                out.append(lines.get(timeout=1.0))
            except queue.Empty:
                assert proc.poll() is None, "".join(out)[-3000:]
        missing = [r for r in ready if not any(r in x for x in out)]
        assert not missing, f"not seen: {missing}\n" + "".join(out)[:2000] + "\n...\n" + "".join(out)[-2000:]
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 130, "".join(out)[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    reader.join(timeout=30)  # the output ends with the process
    while not lines.empty():
        out.append(lines.get())
    text = "".join(out)
    assert "[launch] stopping 3 process(es)" in text, text[-3000:]
    assert "Traceback" not in text, text[-3000:]
    return text


def test_the_report_tables_the_ablations_and_says_which_acted(tmp_path):
    """The ablation table from OUT/eval/ablate_<cost>.json (success, interval, the pairs, McNemar p), the share of
    airl's decisions its plan made, and the machine line."""
    from visirl_bringup.pipeline.report import ablation_table, acted_note
    from visirl_compute.machine import machine_summary

    (tmp_path / "eval").mkdir()
    rows = [{"row": "trained", "successes": 8, "episodes": 30, "ci95": [0.14, 0.44]},
            {"row": "no_change", "successes": 0, "episodes": 30, "ci95": [0.0, 0.114], "only_this": 0,
             "only_trained": 8, "p": 0.0078}]
    (tmp_path / "eval" / "ablate_points_frame_weighted.json").write_text(json.dumps({"seed": 70000, "rows": rows}))
    lines = ablation_table(tmp_path, PipelineConfig(**TINY))
    assert "| trained | 8/30 | 14-44 % | - | - |" in lines and "| no_change | 0/30 | 0-11 % | 0 / 8 | 0.0078 |" in lines
    assert "seeds 70000-70029" in "\n".join(lines)
    assert ablation_table(tmp_path, PipelineConfig(**{**TINY, "ablation_cost": ""})) == []
    assert acted_note({"tracking": {"acted": {"plan": 30, "prior": 90}}}) == "plan 25 % of 120 decisions"
    assert acted_note({"tracking": {}}) == "" and acted_note({}) == ""
    assert "cores" in machine_summary()
    with pytest.raises(ValueError, match="ablation_cost"):
        PipelineConfig(ablation_cost="no_such_cost")
    assert not PipelineConfig(points_costs=()).ablated_cost()  # the default's cost not learned: no table
    cfg = PipelineConfig()
    assert cfg.episodes_for("irl:task_frame@moved_target") == cfg.episodes_for("airl#prior") == 100
    assert cfg.episodes_for("bc") == 30
