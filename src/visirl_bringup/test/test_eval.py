"""Evaluation: success counting agrees with the simulator's predicate, also re-checked from recorded bags."""

import os

import numpy as np
import pytest

from visirl_bringup.bags import EpisodeBags
from visirl_bringup.evaluate import run_episodes, summarize
from visirl_bringup.policy_registry import ExpertPolicy
from visirl_planner.policy_interface import Policy
from visirl_sim.success import success_from_bag
from visirl_sim.config import SimConfig
from visirl_sim.dataset import load_dataset


class Hold(Policy):
    name = "hold"

    def act(self, obs):
        return None


@pytest.mark.parametrize("policy,expected", [("expert", True), ("hold", False)])
def test_success_counts_agree_with_the_sim_and_with_the_bags(policy, expected, tmp_path):
    sim = SimConfig(max_steps=240)
    pol = ExpertPolicy(sim) if policy == "expert" else Hold()
    bags = EpisodeBags(tmp_path / "bags", policy, sim, 7)
    results = run_episodes(pol, [7, 8], sim, recorder=bags, progress=False)
    bags.finish()
    assert [r.success for r in results] == [expected, expected]
    assert [success_from_bag(tmp_path / "bags" / f"eval_00{i}", sim) for i in range(2)] == [expected, expected]
    eps = load_dataset(tmp_path / "bags", rate_hz=None)  # the bags read like recorded demos
    assert [e.success for e in eps] == [expected, expected] and len(eps[0]) == results[0].steps + 1  # + step 0
    s = summarize(results)
    assert s["successes"] == (2 if expected else 0) and s["episodes"] == 2
    # the cube's start position is recorded, and success is split by its distance from the robot's base
    from visirl_sim.panda_env import PandaPickPlaceEnv
    env = PandaPickPlaceEnv(sim)
    for r in results:
        env.reset(r.seed)
        np.testing.assert_allclose(r.cube_xy, env.privileged().small_cube_pose[:2], atol=1e-4)
    env.close()
    split = s["success_by_cube_distance_from_base"]
    assert sum(int(v.split("/")[1]) for v in split.values()) == 2
    assert sum(int(v.split("/")[0]) for v in split.values()) == s["successes"]
    if not expected:
        assert s["failures"] == {"cube on the ground": 2} and results[0].steps == 240


@pytest.mark.slow
def test_eval_through_the_ros_graph_agrees_with_in_process_and_with_its_bags(tmp_path, ros_subprocess_env):
    """`./visirl eval --ros`: sim_node (lockstep) and expert_node as processes give the same episodes, step for
    step, as the in-process loop; bags recorded from the graph re-check to the same success."""
    import json
    import subprocess

    from visirl_testing.processes import cli_command

    out = {}
    for mode in ("in_process", "ros"):
        args = ["eval", "--policy", "expert", "--episodes", "2", "--seed", "7", "--json", str(tmp_path / f"{mode}.json")]
        if mode == "ros":
            args += ["--ros", "--record", str(tmp_path / "bags")]
        res = subprocess.run(cli_command(*args), env=ros_subprocess_env, capture_output=True, text=True, timeout=180)
        assert res.returncode == 0, res.stderr[-2000:]
        out[mode] = json.loads((tmp_path / f"{mode}.json").read_text())
    fields = ("seed", "success", "steps", "reason", "reached", "lifted", "over_target")
    assert [[e[f] for f in fields] for e in out["ros"]["episodes"]] == \
        [[e[f] for f in fields] for e in out["in_process"]["episodes"]]
    for a, b in zip(out["ros"]["episodes"], out["in_process"]["episodes"]):
        assert abs(a["final_distance"] - b["final_distance"]) < 1e-6
    s = out["ros"]["summary"]
    assert s["through"] == "ROS graph" and s["successes"] == 2 and s["rechecked_from_bags"] == 2 and s["recheck_agrees"]
    eps = load_dataset(tmp_path / "bags", rate_hz=None)
    assert len(eps) == 2 and [len(e) for e in eps] == [e["steps"] + 1 for e in out["ros"]["episodes"]]


def test_eval_ros_refuses_bc(ros_subprocess_env):
    import subprocess

    from visirl_testing.processes import cli_command

    res = subprocess.run(cli_command("eval", "--policy", "bc", "--ros"), env=ros_subprocess_env, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 1 and "no node" in res.stderr and "Traceback" not in res.stderr


def test_replay_recovers_commands_that_are_a_linear_function_of_the_start_keypoints(tmp_path):
    from visirl_dynamics.data import Sequence
    from visirl_learning.baselines import fit_replay, load_replay
    from visirl_learning.config import ReplayConfig

    rng = np.random.default_rng(1)
    a = rng.normal(0, 0.01, (6, 8))
    seqs = []
    for e in range(12):
        z = np.repeat(np.concatenate([rng.uniform(10, 50, (1, 3, 2)), np.ones((1, 3, 1))], -1), 10, 0)
        u = np.tile(z[0, :, :2].reshape(-1) @ a, (10, 1)) * np.linspace(1, 2, 10)[:, None]
        u[:, 7] = np.where(np.arange(10) < 5, 0.04, 0.0)  # fingers close at step 5
        seqs.append(Sequence(f"d{e}@0", z.astype(np.float32), np.zeros((10, 9)), u, np.zeros((10, 3)),
                             np.zeros((10, 3)), ["a"] * 10))
    rec = fit_replay(seqs[:10], tmp_path / "replay.safetensors", ReplayConfig(ridges=(1e-6, 10.0)))
    assert rec["ridge"] == 1e-6 and rec["steps"] == 10  # exact linear data: the weakest ridge wins
    model = load_replay(tmp_path / "replay.safetensors")
    for s in seqs[10:]:  # unseen scenes
        np.testing.assert_allclose(model.commands(s.z[0]), s.u, atol=1e-5)
    with pytest.raises(ValueError, match="at least 2"):
        fit_replay(seqs[:1], tmp_path / "x.safetensors", ReplayConfig())


def test_task_frame_evaluates_with_its_planner_settings_unless_flags_say_otherwise():
    import argparse

    from visirl_planner.config import MpcConfig
    from visirl_bringup.eval_cli import add_parser, mpc_config

    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    base = ["eval", "--episodes", "1", "--seed", "0"]
    tf = mpc_config(parser.parse_args(base + ["--policy", "irl:task_frame"]), "irl:task_frame")
    assert (tf.iterations, tf.lr, tf.max_finger_step) == (30, 0.02, 0.08)
    tf = mpc_config(parser.parse_args(base + ["--policy", "irl:task_frame", "--iterations", "12"]), "irl:task_frame")
    assert (tf.iterations, tf.lr) == (12, 0.02)
    assert mpc_config(parser.parse_args(base + ["--policy", "irl:rbf"]), "irl:rbf") == MpcConfig()


def test_reward_agreement_ranks_a_reward_that_follows_the_task_above_one_that_does_not():
    import numpy as np
    import torch

    from visirl_bringup.bench_airl import reward_agreement
    from visirl_compute.stats import auc, spearman

    assert spearman(np.arange(5.0), np.arange(5.0) ** 3) == pytest.approx(1.0)
    assert auc(np.array([1.0, 2.0, 3.0, 4.0]), np.array([0, 0, 1, 1])) == 1.0
    assert auc(np.array([1.0, 1.0]), np.array([0, 1])) == 0.5 and auc(np.ones(3), np.ones(3)) is None
    rng = np.random.default_rng(0)
    dense = rng.uniform(0, 1, (30, 6)).astype(np.float32)
    dense[:10, 3:] = 2.0  # ten episodes lift the cube
    dense[:5, 4:] = 6.0   # five of them put it on the target
    obs = torch.zeros(30, 7, 1)
    obs[:, 1:, 0] = torch.from_numpy(dense)  # the new state carries its dense reward

    class Follows:  # a reward that is the task's progress
        def reward(self, s, s2):
            return s2[:, 0]

    class Noise:
        def reward(self, s, s2):
            return torch.from_numpy(rng.normal(size=len(s)).astype(np.float32))

    buf = {"obs": obs, "dense": torch.from_numpy(dense)}
    good, bad = reward_agreement(Follows(), buf), reward_agreement(Noise(), buf)
    assert good["spearman"] == pytest.approx(1.0) and good["auc_lifted"] == 1.0 and good["auc_on_target"] == 1.0
    assert (good["lifted_episodes"], good["on_target_episodes"]) == (10, 5)
    assert good["stages"]["on the target"] == {"transitions": 10, "mean_reward": 6.0}
    assert abs(bad["spearman"]) < 0.2


def test_bench_paired_pairs_evaluations_on_their_shared_seeds(tmp_path, capsys):
    import argparse
    import json

    from visirl_bringup.bench_paired import cmd_paired

    def write(name, wins, first=0):
        path = tmp_path / name
        path.write_text(json.dumps({"episodes": [{"seed": first + i, "success": w} for i, w in enumerate(wins)]}))
        return path

    a = write("a.json", [1, 1, 0, 0, 1])
    b = write("b.json", [1, 0, 1, 1, 1, 1], first=0)  # one more scene: not shared
    out = tmp_path / "rows.json"
    assert cmd_paired(argparse.Namespace(evals=[a, b], json=out)) == 0
    (row,) = json.loads(out.read_text())
    assert (row["scenes"], row["successes"], row["first_successes"], row["only_this"], row["only_first"]) == (5, 4, 3, 2, 1)
    assert row["p"] == 1.0
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    assert cmd_paired(argparse.Namespace(evals=[a, bad], json=None)) == 1
    assert "bad.json: not an eval --json file" in capsys.readouterr().err


@pytest.mark.slow
def test_eval_with_workers_runs_on_a_ray_of_its_own_beside_a_machine_cluster(monkeypatch, tmp_path):
    """A `ray start --head` on the machine (RAY_TMPDIR holds its record, RAY_ADDRESS names it): `eval --workers 2`
    runs on a local Ray of its own and the head sees no driver; with --ray-address it joins the head (the same
    episodes); with the head gone and only its stale record left, it still runs locally."""
    import json

    from visirl_bringup.cli import main
    from visirl_compute.workers import local_ray_dir
    from visirl_testing.processes import run_captured
    from visirl_testing.ray_cluster import machine_ray_head

    def evaluate(name: str, *extra) -> list:
        out = tmp_path / f"{name}.json"
        code, text = run_captured(main, "eval", "--policy", "expert", "--episodes", "2", "--seed", "20000",
                                  "--max-steps", "20", "--workers", "2", "--json", out, *extra)
        assert code == 0 and out.exists(), text[-2000:]
        return [(e["seed"], e["steps"], e["final_distance"]) for e in json.loads(out.read_text())["episodes"]]

    def local_sessions() -> set:
        """The local Ray sessions this process started (a session's name ends with its driver's pid): tests
        in other processes start theirs in the same folder."""
        mine = f"session_2*_{os.getpid()}"
        return set(local_ray_dir().glob(mine)) if local_ray_dir().exists() else set()

    with machine_ray_head(monkeypatch) as head:
        assert head.record.read_text().strip() == head.address
        monkeypatch.setenv("RAY_ADDRESS", head.address)
        before = local_sessions()
        local = evaluate("local")
        assert head.drivers() == [] and len(local_sessions() - before) == 1
        monkeypatch.delenv("RAY_ADDRESS")
        assert evaluate("joined", "--ray-address", head.address) == local
        assert len(head.drivers()) == 1
        head.kill()
        assert head.record.exists()  # the stale record of a cluster that is gone
        assert evaluate("stale") == local


def test_json_folders_are_made_before_the_work_and_a_folder_is_refused(tmp_path):
    import json

    from visirl_bringup.cli import main
    from visirl_testing.processes import run_captured

    out = tmp_path / "new" / "deeper" / "e.json"
    code, text = run_captured(main, "eval", "--policy", "expert", "--episodes", "1", "--seed", "20000",
                              "--max-steps", "10", "--workers", "1", "--json", out)
    assert code == 0 and json.loads(out.read_text())["summary"]["episodes"] == 1, text[-2000:]
    code, text = run_captured(main, "eval", "--policy", "expert", "--episodes", "1", "--json", tmp_path)
    assert code == 1 and "is a folder" in text and "Traceback" not in text
