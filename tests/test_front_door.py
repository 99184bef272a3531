"""The ./visirl front door: help on every verb, the run verb, env, and one-line errors."""

import os
import subprocess
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
VISIRL = str(ROOT / "visirl")


def visirl(*args, timeout=120, env=None):
    return subprocess.run([VISIRL, *args], capture_output=True, text=True, timeout=timeout, env=env)


@pytest.mark.parametrize("verb", [[], ["setup"], ["build"], ["env"], ["run"], ["test"], ["topic"],
                                  ["topic", "list"], ["topic", "info"], ["topic", "echo"], ["topic", "hz"],
                                  ["topic", "pub"], ["bag"], ["bag", "record"], ["bag", "info"], ["bag", "play"],
                                  ["demos"], ["collect"], ["bench"], ["bench", "sim"], ["bench", "keypoints"],
                                  ["bench", "dynamics"], ["bench", "mpc"], ["train"], ["train", "keypoints"],
                                  ["train", "dynamics"], ["train", "irl"], ["train", "fm"], ["train", "bc"], ["train", "replay"], ["goal"], ["eval"],
                                  ["pipeline"]])
def test_every_verb_has_help(verb):
    res = visirl(*verb, "--help")
    assert res.returncode == 0, res.stderr
    assert "usage" in (res.stdout + res.stderr).lower()


@pytest.mark.parametrize("args,names", [
    (["run", "no_such_pkg", "x"], "no_such_pkg"),
    (["run", "visirl_tools", "no_such_exe"], "no_such_exe"),
    (["no_such_verb"], "no_such_verb"),
    (["topic", "pub", "/x", "no_pkg/msg/Nope", "{}"], "no_pkg/msg/Nope"),
    (["topic", "pub", "/x", "std_msgs/msg/String", "{data: [unclosed"], "YAML"),
    (["topic", "echo", "/no_such_topic", "--spin-time", "0.5"], "/no_such_topic"),
    (["topic", "info", "/no_such_topic", "--spin-time", "0.5"], "/no_such_topic"),
    (["bag", "info", "/no/such/bag"], "/no/such/bag"),
    (["bag", "play", str(ROOT / "src")], str(ROOT / "src")),
    (["demos", "--n", "1", "--out", str(ROOT / "src")], str(ROOT / "src")),
    (["train", "keypoints", "--data", "/no/data", "--out", "/tmp/x.safetensors"], "/no/data"),
    (["train", "dynamics", "--data", "/no/data", "--keypoints", "/no/kp.safetensors", "--out", "/tmp/x.safetensors"],
     "/no/kp.safetensors"),
    (["goal", "--demo", "/no/demo", "--keypoints", "/no/kp.safetensors", "--out", "/tmp/g.npz"], "/no/kp.safetensors"),
    (["run", "visirl_perception", "keypoint_node", "--ros-args", "-p", "checkpoint:=/no/ckpt.safetensors"],
     "/no/ckpt.safetensors"),
    (["train", "irl", "--demos", "/no/demos", "--keypoints", "/no/kp.safetensors", "--dynamics", "/no/d.safetensors",
      "--out", "/tmp/c.safetensors"], "/no/d.safetensors"),
    (["train", "irl", "--cost", "nope", "--demos", "/no/demos", "--keypoints", "/k", "--dynamics", "/d",
      "--out", "/tmp/c.safetensors"], "nope"),
    (["eval", "--policy", "bc", "--models", "/no/models", "--episodes", "1"], "/no/models"),
    (["eval", "--policy", "irl:rbf", "--ros", "--models", "/no/models", "--episodes", "1"], "/no/models"),
    (["train", "replay", "--demos", "/no/demos", "--keypoints", "/no/kp.safetensors", "--out", "/tmp/r.safetensors"],
     "/no/"),
    (["pipeline", "--costs", "nope", "--out", "/tmp/never"], "nope"),
    (["eval", "--policy", "nope", "--models", str(ROOT), "--episodes", "1"], "nope"),
    (["run", "visirl_planner", "trainer_node", "--ros-args", "-p", "output:=/tmp/c.safetensors"], "demos"),
    (["run", "visirl_planner", "mpc_node", "--ros-args", "-p", "dynamics:=/no/dyn.safetensors", "-p", "goal:=/no/g.npz"],
     "/no/dyn.safetensors"),
])
def test_bad_input_is_one_line_naming_it(args, names, ros_subprocess_env):
    res = visirl(*args, env=ros_subprocess_env)
    assert res.returncode != 0
    err = res.stderr.strip()
    assert names in err
    assert "Traceback" not in err and len(err.splitlines()) == 1, err


def test_env_gives_a_sourced_workspace_shell(tmp_path):
    script = ('eval "$(./visirl env)" && cd / && '
              'python -c "import visirl_msgs.msg, rclpy, sensor_msgs.msg; print(\'imports ok\')" && '
              'echo "range=$ROS_AUTOMATIC_DISCOVERY_RANGE domain=$ROS_DOMAIN_ID" && '
              'python -c "from ament_index_python.packages import get_package_prefix as p; '
              'print(p(\'visirl_msgs\')); print(p(\'sensor_msgs\'))"')
    env = {k: v for k, v in os.environ.items() if not k.startswith(("ROS_", "AMENT", "COLCON", "VIRTUAL_ENV"))}
    env["PATH"] = "/usr/local/bin:/usr/bin:/bin:" + str(Path.home() / ".pyenv/shims")
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"  # the front door must override it
    res = subprocess.run(["bash", "-c", script], cwd=ROOT, capture_output=True, text=True, env=env, timeout=120)
    assert res.returncode == 0, res.stderr
    out = res.stdout.splitlines()
    assert "imports ok" in out
    assert any(line.startswith("range=LOCALHOST domain=") and line != "range=LOCALHOST domain=" for line in out)
    assert str(ROOT / "install" / "visirl_msgs") in out


def test_unchanged_workspace_adds_little_time():
    """A ./visirl call when nothing changed must add <= 3 s (it checks hashes, no rebuild)."""
    visirl("run", "visirl_tools")  # make sure any pending build is done
    times = []
    for _ in range(3):
        t0 = time.monotonic()
        res = visirl("run", "visirl_tools")
        times.append(time.monotonic() - t0)
        assert res.returncode == 0 and "synthetic_keypoints" in res.stdout
    assert sorted(times)[1] <= 3.0, times
