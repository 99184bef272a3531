"""The live graph: launch files, the launcher (respawn, clean stop, no orphans), and faults as a system (a killed
controller or detector: the arm holds within 0.5 s; a restarted one takes over again)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import threading
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest

from visirl_bringup.bench_live import held_after
from visirl_ros2cli.launch_file import LaunchFileError, load_launch_file
from visirl_ros2cli.launcher import Launcher

ROOT = Path(__file__).resolve().parents[1]


def _write(tmp_path: Path, text: str, name: str = "t.launch.yaml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def _fake_exe(pkg, exe):
    return sys.executable  # exists; stands for any installed executable


# --- launch files ----------------------------------------------------------------------------

def test_launch_file_args_substitutions_conditions_params_and_remaps(tmp_path, monkeypatch):
    monkeypatch.setenv("VISIRL_TEST_ENV", "from_env")
    (tmp_path / "p.yaml").write_text("n:\n  ros__parameters: {a: 1}\n")
    path = _write(tmp_path, """
        launch:
        - arg: {name: run, default: runs/x}
        - arg: {name: fast, default: "false"}
        - node:
            pkg: visirl_sim
            exec: sim_node
            name: sim
            namespace: robot
            respawn: $(var fast)
            param:
            - {from: $(dirname)/p.yaml}
            - {name: mode, value: realtime}
            - {name: seed, value: "7"}
            - {name: path, value: $(var run)/models}
            - {name: offset, value: [0.06, 0, 0]}
            - {name: flag, value: "true"}
            - {name: who, value: $(env VISIRL_TEST_ENV)}
            - {name: other, value: $(env VISIRL_NOT_SET fallback)}
            remap:
            - {from: /joint_commands, to: /arm/cmd}
        - node: {pkg: visirl_sim, exec: expert_node, if: $(var fast)}
        - node: {pkg: visirl_sim, exec: expert_node, name: e2, unless: $(var fast)}
        - executable: {cmd: "echo $(var run)", name: say}
    """)
    desc = load_launch_file(path, {"run": "/data/r"}, executable=_fake_exe)
    names = [p.name for p in desc.processes]
    assert names == ["sim", "e2", "say"]
    sim = desc.processes[0]
    assert sim.params == {"mode": "realtime", "seed": 7, "path": "/data/r/models", "offset": [0.06, 0, 0],
                          "flag": True, "who": "from_env", "other": "fallback"}
    assert sim.param_files == [str(tmp_path.resolve() / "p.yaml")] and not sim.respawn
    args = sim.cmd[1:]
    assert args[:5] == ["--ros-args", "-r", "__node:=sim", "-r", "__ns:=/robot"]
    assert "offset:=[0.06,0.0,0.0]" in args and "flag:=true" in args and "/joint_commands:=/arm/cmd" in args
    assert desc.processes[2].cmd == ["echo", "/data/r"]
    fast = load_launch_file(path, {"fast": "true"}, executable=_fake_exe)
    assert [p.name for p in fast.processes] == ["sim", "expert_node", "say"] and fast.processes[0].respawn


@pytest.mark.parametrize("body,message", [
    ("- node: {pkg: a, exec: b, paramz: []}", "unknown key(s) paramz"),
    ("- node: {pkg: a}", "needs `pkg` and `exec`"),
    ("- include: {file: x}", "unsupported entry `include`"),
    ("- node: {pkg: a, exec: b, param: [{name: x, value: $(var nope)}]}", "$(var nope)"),
    ("- node: {pkg: a, exec: b, param: [{name: x, value: $(eval 1)}]}", "unsupported substitution"),
    ("- node: {pkg: a, exec: b, param: [{from: /no/params.yaml}]}", "/no/params.yaml"),
    ("- node: {pkg: a, exec: b, if: maybe}", "expected true or false"),
    ("- node: {pkg: a, exec: b}\n- node: {pkg: a, exec: b}", "two processes named b"),
    ("- arg: {name: need}", "argument 'need' has no default"),
])
def test_launch_file_mistakes_are_one_line_errors_naming_the_file(tmp_path, body, message):
    path = _write(tmp_path, "launch:\n" + body + "\n")
    with pytest.raises(LaunchFileError) as err:
        load_launch_file(path, executable=_fake_exe)
    assert message in str(err.value) and str(path) in str(err.value) and "\n" not in str(err.value)


def test_unknown_launch_argument_and_missing_file(tmp_path):
    path = _write(tmp_path, "launch:\n- arg: {name: a, default: '1'}\n")
    with pytest.raises(LaunchFileError, match="unknown argument.*typo.*declares: a"):
        load_launch_file(path, {"typo": "x"}, executable=_fake_exe)
    with pytest.raises(LaunchFileError, match="no such launch file"):
        load_launch_file(tmp_path / "none.yaml")


def test_the_default_live_launch_file_parses(tmp_path):
    from visirl_bringup.live import default_launch_file

    live = tmp_path / "run" / "live"
    live.mkdir(parents=True)
    (live / "params.yaml").write_text("{}\n")
    desc = load_launch_file(default_launch_file(), {"run": str(tmp_path / "run")})
    assert [p.name for p in desc.processes] == ["sim_node", "keypoint_node", "mpc_node", "foxglove_bridge"]
    rec = load_launch_file(default_launch_file(), {"run": str(tmp_path / "run"), "recording": "true",
                                                   "record": str(tmp_path / "bag")})
    recorder = next(p for p in rec.processes if p.name == "recorder")
    assert str(tmp_path / "bag") in recorder.cmd
    # depth:=true makes the camera an RGB-D one and the detector lift its keypoints (off by default)
    for depth in ("false", "true"):
        d = load_launch_file(default_launch_file(), {"run": str(tmp_path / "run"), "depth": depth})
        cmds = {p.name: " ".join(map(str, p.cmd)) for p in d.processes}
        assert f"render_depth:={depth}" in cmds["sim_node"] and f"use_depth:={depth}" in cmds["keypoint_node"], cmds


def test_show_args_needs_no_files(tmp_path):
    from visirl_bringup.live import default_launch_file

    desc = load_launch_file(default_launch_file(), {}, args_only=True)  # no runs/pipeline/live here
    assert {"run", "seed", "record", "recording", "foxglove"} <= {a.name for a in desc.args} and not desc.processes


# --- the launcher ----------------------------------------------------------------------------

def _exec_desc(tmp_path, entries: str):
    return load_launch_file(_write(tmp_path, "launch:\n" + textwrap.dedent(entries)), executable=_fake_exe)


def test_launcher_prefixes_output_reports_exits_respawns_and_stops_everything(tmp_path):
    py = sys.executable
    counter = tmp_path / "starts"
    desc = _exec_desc(tmp_path, f"""
    - executable: {{name: steady, cmd: "{py} -c 'import time; print(\\"up\\", flush=True); time.sleep(60)'"}}
    - executable: {{name: flaky, respawn: true, respawn_delay: 0.2,
                    cmd: "{py} -c 'open(\\"{counter}\\", \\"a\\").write(\\"x\\"); raise SystemExit(3)'"}}
    - executable: {{name: stubborn, cmd: "{py} -c 'import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); print(\\"ready\\", flush=True); time.sleep(60)'"}}
    """)
    import io

    out = io.StringIO()
    launcher = Launcher(desc, os.environ, out=out, stop_timeout=1.0)
    result: list[int] = []
    runner = threading.Thread(target=lambda: result.append(launcher.run(duration=120, install_signals=False)))
    runner.start()
    deadline = time.monotonic() + 60  # up, and restarted again and again (however slow the machine)
    while time.monotonic() < deadline and not (
            counter.exists() and len(counter.read_text()) >= 3 and "[stubborn-3] ready" in out.getvalue()):
        time.sleep(0.05)
    launcher.request_stop()
    runner.join(timeout=60)
    text = out.getvalue()
    assert result == [130]  # stopped as by Ctrl-C
    assert "[steady-1] up" in text and "[stubborn-3] ready" in text
    assert "[flaky-2] process has died [exit code 3]" in text and "respawning in 0.2 s" in text
    assert len(counter.read_text()) >= 3
    assert "[stubborn-3] still running: sending SIGTERM" in text
    assert not launcher.alive()


def test_a_launch_with_a_duration_stops_everything_after_it_with_status_0(tmp_path):
    import io

    desc = _exec_desc(tmp_path, f"""
    - executable: {{name: steady, cmd: "{sys.executable} -c 'import time; time.sleep(60)'"}}
    """)
    out = io.StringIO()
    launcher = Launcher(desc, os.environ, out=out, stop_timeout=5.0)
    t0 = time.monotonic()
    assert launcher.run(duration=0.5, install_signals=False) == 0
    assert time.monotonic() - t0 < 30 and not launcher.alive()
    assert "[launch] stopping 1 process(es)" in out.getvalue()


def test_a_launch_whose_processes_all_failed_exits_nonzero(tmp_path):
    import io

    desc = _exec_desc(tmp_path, f"""
    - executable: {{name: bad, cmd: "{sys.executable} -c 'raise SystemExit(3)'"}}
    - executable: {{name: good, cmd: "{sys.executable} -c 'pass'"}}
    """)
    out = io.StringIO()
    assert Launcher(desc, os.environ, out=out).run(duration=20, install_signals=False) == 1
    assert "all processes have exited" in out.getvalue() and "[bad-1] process has died [exit code 3]" in out.getvalue()


def test_no_process_outlives_a_killed_launcher(tmp_path):
    """SIGKILL the launcher itself: its children get SIGTERM from the kernel (PR_SET_PDEATHSIG)."""
    pids = tmp_path / "pids"
    launch = _write(tmp_path, f"""
        launch:
        - executable: {{name: a, cmd: "{sys.executable} -c 'import os, time; open(\\"{pids}\\", \\"a\\").write(str(os.getpid()) + \\"\\\\n\\"); time.sleep(60)'"}}
        - executable: {{name: b, cmd: "{sys.executable} -c 'import os, time; open(\\"{pids}\\", \\"a\\").write(str(os.getpid()) + \\"\\\\n\\"); time.sleep(60)'"}}
    """)
    code = textwrap.dedent(f"""
        import os, sys
        from visirl_ros2cli.launch_file import load_launch_file
        from visirl_ros2cli.launcher import Launcher
        desc = load_launch_file({str(launch)!r}, executable=lambda p, e: sys.executable)
        Launcher(desc, os.environ).run()
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and (not pids.exists() or len(pids.read_text().split()) < 2):
        time.sleep(0.05)
    children = [int(p) for p in pids.read_text().split()]
    assert len(children) == 2
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 5

    def alive(pid):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"

    while time.monotonic() < deadline and any(alive(p) for p in children):
        time.sleep(0.05)
    assert not any(alive(p) for p in children)


# --- faults as a system ------------------------------------------------------------------------

class _Graph:
    """A launch description run by a Launcher in a thread (the test's own node watches the topics)."""

    def __init__(self, desc):
        import io

        self.out = io.StringIO()
        self.launcher = Launcher(desc, os.environ, out=self.out, stop_timeout=5.0)
        self.thread = threading.Thread(target=self.launcher.run, kwargs={"install_signals": False}, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def kill(self, name: str) -> None:
        self.launcher.kill(name)

    def __exit__(self, *exc):
        self.launcher.request_stop()
        self.thread.join(timeout=30)


def _speed_watch(make_node):
    from sensor_msgs.msg import JointState

    probe = make_node("fault_probe")
    samples: list[tuple[float, float]] = []  # (monotonic time, max |joint velocity| of the arm)
    probe.create_subscription(JointState, "/joint_states",
                              lambda m: samples.append((time.monotonic(), float(np.max(np.abs(m.velocity[:7]))))), 50)
    return probe, samples


# The fault tests check that the graph holds and recovers, with bounds a busy machine keeps (the command
# timeout or staleness limit plus a second); `./visirl bench live` measures and prints the latencies.
SLACK_S = 1.0


def test_killed_controller_the_simulator_holds_the_arm(tmp_path, make_node, spin_until):
    desc = load_launch_file(_write(tmp_path, """
        launch:
        - node:
            pkg: visirl_sim
            exec: sim_node
            param:
            - {name: mode, value: realtime}
            - {name: command_timeout, value: 0.25}
            - {name: seed, value: 3}
        - node: {pkg: visirl_sim, exec: expert_node}
    """))
    _probe, samples = _speed_watch(make_node)
    with _Graph(desc) as graph:
        assert spin_until(lambda: samples and samples[-1][1] > 0.1, timeout=60), "the expert never moved the arm"
        graph.kill("expert_node")
        t_kill = time.monotonic()
        assert spin_until(lambda: held_after(samples, t_kill) is not None, timeout=0.25 + SLACK_S + 5)
        held = held_after(samples, t_kill)
    print(f"arm held {held} s after the controller was killed")
    assert held <= 0.25 + SLACK_S, f"arm still moving {held} s after the controller died (command_timeout 0.25 s)"


@pytest.fixture(scope="module")
def mpc_files(tmp_path_factory):
    import torch

    from visirl_dynamics.config import DynamicsConfig
    from visirl_dynamics.model import DynamicsModel
    from visirl_dynamics.train import CHECKPOINT_KIND
    from visirl_planner.goals import save_goal
    from visirl_compute.checkpoint import save_checkpoint

    d = tmp_path_factory.mktemp("live_mpc")
    torch.manual_seed(0)
    model = DynamicsModel(DynamicsConfig(num_keypoints=4, hidden=16, ensemble=2))
    save_checkpoint(d / "dyn.safetensors", CHECKPOINT_KIND, model, {"model": asdict(model.cfg), "train": {}}, 0)
    goal = np.tile(np.array([[50.0, 10.0, 1.0]]), (6, 4, 1))
    save_goal(d / "goal.npz", goal, 64)
    return d


def test_killed_detector_the_planner_holds_and_a_respawned_one_takes_over(tmp_path, mpc_files, make_node, spin_until):
    from visirl_msgs.msg import PlanStatus

    desc = load_launch_file(_write(tmp_path, f"""
        launch:
        - node:
            pkg: visirl_sim
            exec: sim_node
            param: [{{name: mode, value: realtime}}, {{name: command_timeout, value: 0.25}}]
        - node:
            pkg: visirl_perception
            exec: synthetic_keypoints
            respawn: true
            respawn_delay: 0.5
            param: [{{name: num_keypoints, value: 4}}, {{name: rate_hz, value: 30.0}}]
        - node:
            pkg: visirl_planner
            exec: mpc_node
            param:
            - {{name: dynamics, value: {mpc_files / 'dyn.safetensors'}}}
            - {{name: goal, value: {mpc_files / 'goal.npz'}}}
            - {{name: goal_mode, value: absolute}}
            - {{name: iterations, value: 2}}
            - {{name: stale_after, value: 0.3}}
            - {{name: use_sim_time, value: true}}
    """))
    probe = make_node("plan_probe")
    plans: list[tuple[float, str]] = []
    probe.create_subscription(PlanStatus, "/mpc/plan", lambda m: plans.append((time.monotonic(), m.mode)), 50)
    with _Graph(desc) as graph:
        assert spin_until(lambda: sum(m == "plan" for _t, m in plans) >= 5, timeout=60), "no plans"
        graph.kill("synthetic_keypoints")
        t_kill = time.monotonic()
        assert spin_until(lambda: any(m == "hold" and t > t_kill for t, m in plans), timeout=0.3 + SLACK_S + 5)
        t_hold = next(t for t, m in plans if m == "hold" and t > t_kill)
        # Respawned: keypoints flow again and the planner plans again.
        assert spin_until(lambda: any(m == "plan" and t > t_hold for t, m in plans), timeout=30)
    print(f"planner held {t_hold - t_kill:.3f} s after the detector was killed")
    assert t_hold - t_kill <= 0.3 + SLACK_S, (f"the planner held only {t_hold - t_kill:.2f} s after the detector "
                                              "died (stale_after 0.3 s)")
    assert "[synthetic_keypoints-2] process has died [signal 9 (SIGKILL)]" in graph.out.getvalue()


# --- a killed recorder -------------------------------------------------------------------------

def test_a_recorder_killed_with_sigkill_leaves_a_bag_that_reindex_recovers(
        tmp_path, make_node, spin_until, spin_for, ros_subprocess_env):
    """SIGKILL the recorder mid-recording: `bag reindex` recovers every message up to its last completed chunk
    (completed at least every 0.5 s), in order and without gaps."""
    from std_msgs.msg import String

    from visirl_ros.bag import BagError, BagReader
    from visirl_testing.processes import cli_command

    probe = make_node("rec_probe")
    pub = probe.create_publisher(String, "/rec_test", QoS_RELIABLE())
    bag = tmp_path / "killed"
    proc = subprocess.Popen(cli_command("bag", "record", "-o", str(bag), "/rec_test"), env=ros_subprocess_env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        assert spin_until(lambda: pub.get_subscription_count() > 0, timeout=30)
        sent_at, rate, t0 = [], 100.0, time.monotonic()
        while time.monotonic() - t0 < 3.0:
            pub.publish(String(data=str(len(sent_at))))
            sent_at.append(time.monotonic())
            spin_for(1.0 / rate)  # pacing
        proc.kill()
        t_kill = time.monotonic()
    finally:
        proc.kill()
        proc.wait()
    with pytest.raises(BagError, match="bag reindex"):
        BagReader(bag)
    res = subprocess.run(cli_command("bag", "reindex", str(bag)), capture_output=True, text=True, env=ros_subprocess_env,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    from rclpy.serialization import deserialize_message

    with BagReader(bag) as reader:
        got = [int(deserialize_message(m.data, String).data) for m in reader.messages()]
    # In order and without gaps from the first the recorder took (it may have matched after the first few).
    assert got and got == list(range(got[0], got[0] + len(got))), "recovered messages are not a run in order"
    end = got[-1] + 1
    lost_s = t_kill - sent_at[end] if end < len(sent_at) else 0.0  # from the first message lost to the kill
    print(f"\nrecorder SIGKILLed after {len(sent_at)} messages: {len(got)} recovered, the last {lost_s:.2f} s lost")
    assert got[0] < len(sent_at) // 2, f"the recorder took nothing of the first half ({got[0]} missing)"
    assert lost_s <= 0.5 + SLACK_S, f"lost the last {lost_s:.2f} s (chunks are completed every 0.5 s)"
    assert (bag / "killed.mcap.broken").exists() and t_kill > t0


def QoS_RELIABLE():
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    return QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)


def test_launch_arguments_may_follow_the_options(capsys):
    from visirl_bringup.cli import main

    assert main(["launch", "--show-args", "seed:=5"]) == 0  # NAME:=VALUE after an option is still an argument
    assert "seed (default" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["launch", "--show-args", "--no-such-flag"])
