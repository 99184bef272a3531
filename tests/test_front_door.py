"""The ./visirl front door: help on every verb, the run verb, env, and one-line errors."""

import argparse
import hashlib
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
VISIRL = str(ROOT / "visirl")


def visirl(*args, timeout=120, env=None):
    return subprocess.run([VISIRL, *args], capture_output=True, text=True, timeout=timeout, env=env)


def _verb_paths(parser: argparse.ArgumentParser, prefix: tuple = ()):
    """Every verb and sub-verb the parser knows, with its own parser (derived from the code, never listed)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield prefix + (name,), sub
                yield from _verb_paths(sub, prefix + (name,))


def _parser():
    from visirl_bringup.cli import build_parser

    return build_parser()


PYTHON_VERBS = dict(_verb_paths(_parser()))
SHELL_VERBS = ["setup", "build", "env", "run", "test"]  # the front door's own verbs (bash), checked below


def _dispatched_verbs() -> set[str]:
    """The verbs the ./visirl script hands to the Python dispatcher (its `case` line before `py "$verb"`)."""
    text = Path(VISIRL).read_text()
    m = re.search(r'^\s*([a-z|-]+)\)\s*\n\s*bootstrap; py "\$verb" "\$@";;', text, re.M)
    assert m, "the front door's dispatch line moved: update this test"
    return set(m.group(1).split("|"))


@pytest.fixture
def in_process(capsys):
    """`./visirl VERB ...` through visirl_bringup.cli.main in this process: (status, stdout, stderr). The signal
    handlers main installs are put back afterwards."""
    import signal

    from visirl_bringup.cli import main

    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

    def run(*argv):
        capsys.readouterr()
        try:
            code = main(list(argv))
        except SystemExit as exc:
            code = exc.code
        finally:
            for s, h in saved.items():
                signal.signal(s, h)
        out, err = capsys.readouterr()
        return code, out, err

    return run


def test_the_front_door_dispatches_every_verb_of_the_parser():
    top = {path[0] for path in PYTHON_VERBS}
    assert _dispatched_verbs() == top
    usage = visirl("--help", timeout=30)
    assert usage.returncode == 0, usage.stderr
    for verb in sorted(top | set(SHELL_VERBS)):
        assert re.search(rf"(^|\s){re.escape(verb)}(\s|$)", usage.stdout, re.M), f"./visirl --help omits {verb}"


def test_sub_verb_lists_in_the_help_name_every_sub_verb():
    """bench and train show their sub-verbs in a hand-written metavar: it must list exactly the parsers."""
    for path, parser in [((), _parser()), *PYTHON_VERBS.items()]:
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction) and "|" in (action.metavar or ""):
                shown = set(action.metavar.strip("<>").split("|"))
                assert shown == set(action.choices), (path, shown ^ set(action.choices))


@pytest.mark.parametrize("path", sorted(PYTHON_VERBS), ids=" ".join)
def test_every_verb_has_help(path, in_process):
    code, out, _ = in_process(*path, "--help")
    assert code == 0
    assert out.startswith(f"usage: ./visirl {' '.join(path)}"), out[:200]
    undocumented = [a.dest for a in PYTHON_VERBS[path]._actions
                    if not isinstance(a, argparse._SubParsersAction) and not a.help and a.dest != "help"]
    assert not undocumented, f"options without help: {undocumented}"


@pytest.mark.parametrize("verb", [[], *([v] for v in SHELL_VERBS), *([v] for v in sorted({p[0] for p in PYTHON_VERBS}))],
                         ids=lambda v: " ".join(v) or "(none)")
def test_each_verb_answers_help_through_the_front_door(verb):
    res = visirl(*verb, "--help")
    assert res.returncode == 0, res.stderr
    assert "usage" in (res.stdout + res.stderr).lower()


def test_the_verbs_parsers_import_no_torch():
    """Every verb's --help and every argument error answers without importing torch (~3 s of a 2-core VM's
    start-up, once per command): the parsers read config dataclasses from torch-free modules only."""
    code = ("import sys; from visirl_bringup.cli import build_parser; build_parser(); "
            "print(sorted(m for m in sys.modules if m == 'torch' or m.startswith('torch.')))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip() == "[]", res.stdout[:500]


def _one_line_naming(err: str, names: str) -> None:
    err = err.strip()
    assert names in err, err[-2000:]
    assert "Traceback" not in err and len(err.splitlines()) == 1, err[-2000:]


@pytest.mark.parametrize("args,names", [
    (["bag", "info", "/no/such/bag"], "/no/such/bag"),
    (["bag", "play", str(ROOT / "src")], str(ROOT / "src")),
    (["demos", "--n", "1", "--out", str(ROOT / "src")], str(ROOT / "src")),
    (["train", "keypoints", "--data", "/no/data", "--out", "/tmp/x.safetensors"], "/no/data"),
    (["train", "dynamics", "--data", "/no/data", "--keypoints", "/no/kp.safetensors", "--out", "/tmp/x.safetensors"],
     "/no/kp.safetensors"),
    (["goal", "--demo", "/no/demo", "--keypoints", "/no/kp.safetensors", "--out", "/tmp/g.npz"], "/no/kp.safetensors"),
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
])
def test_bad_input_is_one_line_naming_it(args, names, in_process):
    """Refusals of the Python verbs, through main() in this process (the front door only hands them on)."""
    code, _, err = in_process(*args)
    assert code not in (0, None)
    _one_line_naming(err, names)


@pytest.mark.parametrize("args,names", [
    (["run", "no_such_pkg", "x"], "no_such_pkg"),
    (["run", "visirl_ros2cli", "no_such_exe"], "no_such_exe"),
    (["no_such_verb"], "no_such_verb"),
    (["topic", "pub", "/x", "no_pkg/msg/Nope", "{}"], "no_pkg/msg/Nope"),
    (["topic", "pub", "/x", "std_msgs/msg/String", "{data: [unclosed"], "YAML"),
    (["topic", "echo", "/no_such_topic", "--spin-time", "0.5"], "/no_such_topic"),
    (["topic", "info", "/no_such_topic", "--spin-time", "0.5"], "/no_such_topic"),
    (["run", "visirl_perception", "keypoint_node", "--ros-args", "-p", "checkpoint:=/no/ckpt.safetensors"],
     "/no/ckpt.safetensors"),
    (["run", "visirl_learning", "trainer_node", "--ros-args", "-p", "output:=/tmp/c.safetensors"], "demos"),
    (["run", "visirl_planner", "mpc_node", "--ros-args", "-p", "dynamics:=/no/dyn.safetensors", "-p", "goal:=/no/g.npz"],
     "/no/dyn.safetensors"),
    (["launch", "/no/such.launch.yaml"], "/no/such.launch.yaml"),
    (["launch", "run:=/no/run"], "/no/run"),
    (["launch", "nonsense"], "nonsense"),
    (["service", "call", "/no_such_service", "--timeout", "0.5"], "/no_such_service"),
    (["service", "call", "/x", "no_pkg/srv/Nope", "{}"], "no_pkg/srv/Nope"),
    (["param", "get", "/no_such_node", "x", "--timeout", "0.5"], "/no_such_node"),
    (["run", "visirl_sim", "sim_node", "--ros-args", "-p", "camera_from:=/no/kp.safetensors"], "/no/kp.safetensors"),
    (["run", "visirl_ros2cli", "foxglove_bridge", "--ros-args", "-p", "host:=0.0.0.0"], "0.0.0.0"),
])
def test_bad_input_through_the_front_door_is_one_line_naming_it(args, names, ros_subprocess_env):
    """What runs as a process of its own (nodes, the front door's verbs) or joins the ROS graph."""
    res = visirl(*args, env=ros_subprocess_env)
    assert res.returncode != 0
    _one_line_naming(res.stderr, names)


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


def test_unchanged_workspace_is_not_rebuilt():
    """A ./visirl call when nothing changed checks hashes and builds nothing: no colcon run, install/ untouched.
    Its time is compared with the bare interpreter's start-up measured here, generously (a busy machine)."""
    visirl("run", "visirl_ros2cli")  # make sure any pending build is done
    marker = ROOT / "install" / ".visirl-build"
    before = marker.stat().st_mtime_ns
    t0 = time.monotonic()
    subprocess.run([str(ROOT / ".venv/bin/python"), "-c", "import rclpy"], check=True, timeout=60)
    bare = time.monotonic() - t0
    t0 = time.monotonic()
    res = visirl("run", "visirl_ros2cli")
    took = time.monotonic() - t0
    assert res.returncode == 0 and "foxglove_bridge" in res.stdout, res.stderr
    assert "building the workspace" not in res.stderr
    assert marker.stat().st_mtime_ns == before
    assert took <= 5 * bare + 5.0, (took, bare)


# ---------------------------------------------------------------------------------------------
# Usage, interpreter checks, broken and moved .venv. These run a copy of the script in a throwaway
# checkout under tmp_path (ROOT is where the script lies), so the real .venv, build/ and install/
# are never touched; colcon there is a stand-in script, so nothing is really built.
# ---------------------------------------------------------------------------------------------

BASE_PYTHON = getattr(sys, "_base_executable", sys.executable)  # the 3.11 the real .venv was made with

FAKE_COLCON = """#!{venv}/bin/python
# Stand-in for colcon: what colcon --symlink-install does that matters here, an executable whose #!
# line names the interpreter colcon runs with.
import os, sys
assert sys.argv[1] == "build", sys.argv
os.makedirs("install/pkg/lib/pkg", exist_ok=True)
with open("install/setup.bash", "w") as f:
    f.write("")
with open("install/pkg/lib/pkg/node", "w") as f:
    f.write("#!" + sys.executable + "\\n")
with open("install/local_setup.sh", "w") as f:
    f.write('_colcon_prefix_sh_COLCON_CURRENT_PREFIX="' + os.path.abspath("install") + '"\\n')
"""


def fake_checkout(where: Path) -> Path:
    """A checkout with just what the front door reads: the script, requirements.txt, colcon files, src/."""
    (where / "src").mkdir(parents=True)
    shutil.copy2(VISIRL, where / "visirl")
    (where / "requirements.txt").write_text("# nothing pinned in this test checkout\n")
    (where / "colcon.meta").write_text("{}\n")
    (where / "colcon_defaults.yaml").write_text("{}\n")
    return where


def make_venv(root: Path, with_colcon=True) -> Path:
    """A real Python 3.11 venv without pip (fast to make); marked as holding requirements.txt."""
    venv = root / ".venv"
    subprocess.run([BASE_PYTHON, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=60)
    digest = hashlib.sha1((root / "requirements.txt").read_bytes()).hexdigest()
    (venv / ".visirl-requirements").write_text(digest + "\n")
    if with_colcon:
        colcon = venv / "bin" / "colcon"
        colcon.write_text(FAKE_COLCON.format(venv=venv))
        colcon.chmod(0o755)
    return venv


def front_door(root: Path, *args, **extra_env):
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("ROS_", "AMENT", "COLCON", "VIRTUAL_ENV", "VISIRL_", "CMAKE_PREFIX"))}
    env.update(extra_env)
    return subprocess.run([str(root / "visirl"), *args], cwd=root, capture_output=True, text=True,
                          timeout=60, env=env)


def one_line_error(res) -> str:
    err = res.stderr.strip()
    assert res.returncode == 2, (res.returncode, res.stderr)
    assert len(err.splitlines()) == 1 and err.startswith("visirl: error: "), err
    return err


def shebang(path: Path) -> str:
    return path.read_text().splitlines()[0]


def test_visirl_python_of_another_version_is_refused(tmp_path):
    root = fake_checkout(tmp_path / "checkout")
    fake = tmp_path / "python3.12"
    fake.write_text(f'#!/bin/sh\n[ "$1" = --version ] && {{ echo "Python 3.12.1"; exit 0; }}\nexec {BASE_PYTHON} "$@"\n')
    fake.chmod(0o755)
    err = one_line_error(front_door(root, "build", VISIRL_PYTHON=str(fake)))
    assert f"VISIRL_PYTHON={fake} is Python 3.12.1 (needs 3.11)" in err
    assert not (root / ".venv").exists()


def test_visirl_python_that_is_missing_is_named(tmp_path):
    root = fake_checkout(tmp_path / "checkout")
    err = one_line_error(front_door(root, "build", VISIRL_PYTHON=str(tmp_path / "no-python")))
    assert f"VISIRL_PYTHON={tmp_path / 'no-python'} not found" in err


def test_visirl_python_3_11_is_accepted(tmp_path):
    root = fake_checkout(tmp_path / "checkout")
    make_venv(root)
    res = front_door(root, "build", VISIRL_PYTHON=BASE_PYTHON)
    assert res.returncode == 0, res.stderr


def test_venv_without_pip_is_one_line(tmp_path):
    root = fake_checkout(tmp_path / "checkout")
    venv = make_venv(root, with_colcon=False)
    (venv / ".visirl-requirements").unlink()  # so the front door wants to pip install
    err = one_line_error(front_door(root, "build"))
    assert ".venv has no pip" in err and f"remove {venv} and run again" in err


def test_venv_of_another_python_is_one_line(tmp_path):
    root = fake_checkout(tmp_path / "checkout")
    venv = make_venv(root)
    cfg = venv / "pyvenv.cfg"
    cfg.write_text(re.sub(r"(?m)^version\s*=.*$", "version = 3.12.1", cfg.read_text()))
    err = one_line_error(front_door(root, "build"))
    assert f".venv was made by Python 3.12 (needs 3.11): remove {venv} and run again" in err


def test_venv_with_a_dangling_python_is_one_line(tmp_path):
    root = fake_checkout(tmp_path / "checkout")
    (root / ".venv" / "bin").mkdir(parents=True)
    (root / ".venv" / "bin" / "python").symlink_to(tmp_path / "gone" / "python3.11")
    err = one_line_error(front_door(root, "build"))
    assert f"points at {tmp_path / 'gone' / 'python3.11'}, which does not exist" in err
    assert f"remove {root / '.venv'} and run again" in err


def test_venv_marker_of_the_older_form_needs_no_reinstall(tmp_path):
    """.visirl-requirements used to hash requirements.txt's path too: a venv marked so is not reinstalled."""
    root = fake_checkout(tmp_path / "checkout")
    venv = make_venv(root)  # no pip: a reinstall would fail
    req = root / "requirements.txt"
    line = f"{hashlib.sha1(req.read_bytes()).hexdigest()}  {req}\n"
    (venv / ".visirl-requirements").write_text(hashlib.sha1(line.encode()).hexdigest() + "\n")
    res = front_door(root, "build")
    assert res.returncode == 0, res.stderr
    assert (venv / ".visirl-requirements").read_text().strip() == hashlib.sha1(req.read_bytes()).hexdigest()


@pytest.mark.parametrize("how", ["move", "copy"])
def test_moved_checkout_repairs_its_scripts(tmp_path, how):
    old = fake_checkout(tmp_path / "old")
    make_venv(old)
    res = front_door(old, "build")
    assert res.returncode == 0, res.stderr
    assert shebang(old / "install/pkg/lib/pkg/node") == f"#!{old}/.venv/bin/python"
    (old / "build" / "stale").write_text("made in the old place")
    (old / "install" / "stale").write_text("made in the old place")

    new = tmp_path / "new"
    if how == "move":
        old.rename(new)
    else:
        shutil.copytree(old, new, symlinks=True)
    res = front_door(new, "build")
    assert res.returncode == 0, res.stderr
    assert f"the checkout moved from {old}" in res.stderr
    venv = new / ".venv"
    assert shebang(venv / "bin/colcon") == f"#!{venv}/bin/python"
    assert f'VIRTUAL_ENV="{venv}"' in (venv / "bin/activate").read_text()
    assert shebang(new / "install/pkg/lib/pkg/node") == f"#!{venv}/bin/python"
    assert not (new / "build" / "stale").exists() and not (new / "install" / "stale").exists()
    assert (venv / ".visirl-root").read_text().strip() == str(new)
    assert (new / "install" / ".visirl-root").read_text().strip() == str(new)
    if how == "copy":  # the original is left as it was
        assert shebang(old / ".venv/bin/colcon") == f"#!{old}/.venv/bin/python"

    res = front_door(new, "build")  # repaired once: the next call finds nothing to repair
    assert res.returncode == 0, res.stderr
    assert "moved" not in res.stderr


def test_install_from_before_the_marker_is_recognised_as_moved(tmp_path):
    """install/ made before .visirl-root existed: colcon's own prefix line tells where it was made."""
    old = fake_checkout(tmp_path / "old")
    make_venv(old)
    assert front_door(old, "build").returncode == 0
    for marker in [old / "install/.visirl-root", old / "build/.visirl-root", old / ".venv/.visirl-root"]:
        marker.unlink(missing_ok=True)
    old.rename(tmp_path / "new")
    res = front_door(tmp_path / "new", "build")
    assert res.returncode == 0, res.stderr
    assert res.stderr.count(f"the checkout moved from {old}") == 2, res.stderr  # .venv and build/install
    assert shebang(tmp_path / "new/install/pkg/lib/pkg/node") == f"#!{tmp_path}/new/.venv/bin/python"


@pytest.mark.slow
def test_corrupt_checkpoint_goal_file_bag_and_launch_file_at_start_up_are_one_line_errors(tmp_path,
                                                                                          ros_subprocess_env,
                                                                                          in_process):
    """What a node or verb reads at start-up, corrupted: one line naming the file, no traceback."""
    junk = b"\x00not what it claims to be\xff" * 50
    ckpt, goal, bag, launch = (tmp_path / "kp.safetensors", tmp_path / "goal.npz", tmp_path / "bag",
                               tmp_path / "x.launch.yaml")
    ckpt.write_bytes(junk)
    goal.write_bytes(junk)
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {relative_file_paths: [bag.mcap]}\n")
    (bag / "bag.mcap").write_bytes(junk)
    launch.write_text("launch: [{node: {pkg: visirl_sim\n")
    dyn = tmp_path / "dyn.safetensors"
    dyn.write_bytes(junk)
    cases = [
        (["run", "visirl_perception", "keypoint_node", "--ros-args", "-p", f"checkpoint:={ckpt}"], ckpt),
        (["run", "visirl_sim", "sim_node", "--ros-args", "-p", f"camera_from:={ckpt}"], ckpt),
        (["run", "visirl_planner", "mpc_node", "--ros-args", "-p", f"dynamics:={dyn}", "-p", f"goal:={goal}"], dyn),
    ]
    for args, name in cases:  # the nodes: processes of their own
        res = visirl(*args, env=ros_subprocess_env, timeout=60)
        err = res.stderr.strip()
        assert res.returncode != 0, args
        assert str(name) in err and "Traceback" not in err, (args, err[-2000:])
    for args, name in [(["bag", "play", str(bag)], bag), (["bag", "info", str(bag)], bag),
                       (["launch", str(launch)], launch)]:  # the Python verbs, through main() here
        code, _, err = in_process(*args)
        assert code not in (0, None), args
        assert str(name) in err and "Traceback" not in err, (args, err[-2000:])


def test_corrupt_goal_file_for_mpc_node_is_one_line(tmp_path, ros_subprocess_env):
    import torch

    from visirl_dynamics.config import DynamicsConfig
    from visirl_dynamics.model import DynamicsModel
    from visirl_dynamics.train import CHECKPOINT_KIND
    from visirl_compute.checkpoint import save_checkpoint
    from dataclasses import asdict

    torch.manual_seed(0)
    model = DynamicsModel(DynamicsConfig(num_keypoints=4, hidden=8, ensemble=1))
    save_checkpoint(tmp_path / "dyn.safetensors", CHECKPOINT_KIND, model, {"model": asdict(model.cfg), "train": {}}, 0)
    goal = tmp_path / "goal.npz"
    goal.write_bytes(b"PK\x03\x04 truncated zip" * 10)
    res = visirl("run", "visirl_planner", "mpc_node", "--ros-args", "-p", f"dynamics:={tmp_path / 'dyn.safetensors'}",
                 "-p", f"goal:={goal}", env=ros_subprocess_env, timeout=60)
    assert res.returncode != 0 and str(goal) in res.stderr and "Traceback" not in res.stderr, res.stderr[-2000:]


def test_ctrl_c_and_sigterm_stop_verbs_quietly_with_a_nonzero_status(tmp_path, ros_subprocess_env, make_node,
                                                                     spin_until):
    """topic echo waiting for a message, bag play --loop: SIGINT -> 130, SIGTERM -> 143, no traceback."""
    import signal

    from visirl_ros.bag import BagWriter
    from visirl_testing.processes import cli_command

    bag = tmp_path / "loop"
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    with BagWriter(bag) as w:
        w.add_topic("/loop_test", "std_msgs/msg/String")
        for i in range(20):
            w.write("/loop_test", 1_000_000_000 + i * 10_000_000, serialize_message(String(data=str(i))))
    node = make_node("signal_watch")
    for args in (["topic", "echo", "/never_published", "std_msgs/msg/String"], ["bag", "play", "--loop", str(bag)]):
        def endpoints() -> int:
            return node.count_subscribers(args[2]) if args[0] == "topic" else node.count_publishers("/loop_test")

        for sig, code in ((signal.SIGINT, 130), (signal.SIGTERM, 143)):
            proc = subprocess.Popen(cli_command(*args), env=ros_subprocess_env, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
            # Up and in its loop: its subscription / publisher is in the graph.
            assert spin_until(lambda: endpoints() > 0, timeout=60), (args, sig)
            proc.send_signal(sig)
            out, err = proc.communicate(timeout=30)
            spin_until(lambda: endpoints() == 0, timeout=30)  # gone from the graph before the next one starts
            assert proc.returncode == code, (args, sig, proc.returncode, err[-2000:])
            assert "Traceback" not in err and "Failed to publish" not in err, (args, sig, err[-2000:])
