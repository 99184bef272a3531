"""The workspace as ROS tools see it: packages in the ament index, executables where `ros2 run` looks."""

import configparser
import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_prefix, get_package_share_directory

ROOT = Path(__file__).resolve().parents[1]
PYTHON_PACKAGES = sorted(x.parent.name for x in (ROOT / "src").glob("*/package.xml")
                         if ET.parse(x).getroot().findtext("export/build_type") == "ament_python")


def console_scripts(pkg: str) -> list[str]:
    """The executables a package's setup.py declares (`name = module:function` entry points)."""
    return re.findall(r'"(\w+) = [\w.]+:\w+"', (ROOT / "src" / pkg / "setup.py").read_text())


@pytest.mark.parametrize("pkg", PYTHON_PACKAGES)
def test_python_package_layout(pkg):
    src = ROOT / "src" / pkg
    manifest = ET.parse(src / "package.xml").getroot()
    assert manifest.findtext("name") == pkg
    assert manifest.find("export/build_type").text == "ament_python"
    cfg = configparser.ConfigParser()
    cfg.read(src / "setup.cfg")
    assert cfg["develop"]["script_dir"] == f"$base/lib/{pkg}"
    assert cfg["install"]["install_scripts"] == f"$base/lib/{pkg}"
    assert (src / "resource" / pkg).is_file() and (src / "test").is_dir()
    # Installed and found through the ament index, as ros2 run would find it.
    assert Path(get_package_prefix(pkg)) == ROOT / "install" / pkg
    assert (Path(get_package_share_directory(pkg)) / "package.xml").is_file()


def test_messages_are_installed_with_their_definitions():
    from visirl_msgs.msg import EpisodeStatus, Keypoints, Metric, TrainingProgress

    share = Path(get_package_share_directory("visirl_msgs"))
    for cls in (Keypoints, EpisodeStatus, Metric, TrainingProgress):
        assert (share / "msg" / f"{cls.__name__}.msg").is_file()
    assert set(Keypoints.get_fields_and_field_types()) == {"header", "width", "height", "x", "y", "intensity",
                                                           "points_frame_id", "points"}
    assert {"episode", "seed", "step", "phase", "done", "success"} <= set(EpisodeStatus.get_fields_and_field_types())
    assert {"stage", "iteration", "total", "loss", "metrics"} <= set(TrainingProgress.get_fields_and_field_types())


def test_tf_message_is_built_in_the_workspace_with_upstreams_definition():
    """tf2_msgs/TFMessage (no Jazzy wheel on PyPI): built from src/tf2_msgs, the type every ROS 2 tool expects."""
    from tf2_msgs.msg import TFMessage

    share = Path(get_package_share_directory("tf2_msgs"))
    assert Path(get_package_prefix("tf2_msgs")) == ROOT / "install" / "tf2_msgs"
    assert (share / "msg" / "TFMessage.msg").read_text().split() == ["geometry_msgs/TransformStamped[]", "transforms"]
    assert TFMessage.get_fields_and_field_types() == {"transforms": "sequence<geometry_msgs/TransformStamped>"}


def test_every_ament_python_package_is_checked():
    assert {"visirl_compute", "visirl_ros", "visirl_ros2cli", "visirl_testing", "visirl_sim",
            "visirl_bringup"} <= set(PYTHON_PACKAGES)


@pytest.mark.parametrize("pkg", [p for p in PYTHON_PACKAGES if console_scripts(p)])
def test_executables_installed_where_ros2_run_looks(pkg):
    for name in console_scripts(pkg):
        exe = Path(get_package_prefix(pkg)) / "lib" / pkg / name
        assert exe.is_file() and os.access(exe, os.X_OK), exe


def test_the_test_session_runs_on_a_domain_of_its_own(ros_context):
    """The contexts the fixtures make use this session's domain, never the checkout's (the user's live graph),
    with LOCALHOST discovery; child processes get the same."""
    import subprocess
    import sys

    from visirl_ros.ros_env import checkout_domain_id

    domain = ros_context.get_domain_id()
    assert domain == int(os.environ["ROS_DOMAIN_ID"]) and domain != checkout_domain_id(str(ROOT))
    code = ("import os, rclpy; c = rclpy.Context(); rclpy.init(context=c); "
            "print(c.get_domain_id(), os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']); rclpy.shutdown(context=c)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.split() == [str(domain), "LOCALHOST"]


def test_network_rule_overrides_subnet():
    from visirl_ros.ros_env import apply_network_defaults

    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "VISIRL_ROOT": "/x"}
    apply_network_defaults(env)
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and env["ROS_DOMAIN_ID"]
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF", "ROS_DOMAIN_ID": "7"}
    apply_network_defaults(env)
    assert env == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF", "ROS_DOMAIN_ID": "7"}


def test_checkout_domain_id_agrees_with_the_script():
    import subprocess

    from visirl_ros.ros_env import checkout_domain_id

    env = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}
    out = subprocess.run(["bash", "-c", 'eval "$(./visirl env)" && echo $ROS_DOMAIN_ID'], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=120)
    assert int(out.stdout.strip().splitlines()[-1]) == checkout_domain_id(str(ROOT))


def test_domain_claims_are_exclusive_between_processes_and_end_with_them(ros_context):
    """claim_domain_id: a process never gets a domain another one holds (this test session's included), and a
    killed process's claim is free again."""
    import subprocess
    import sys

    ours = ros_context.get_domain_id()
    env = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}  # only the locks may keep them apart
    code = ("import sys, time; from visirl_ros.ros_env import claim_domain_id; "
            "print(claim_domain_id(start=int(sys.argv[1])), flush=True); time.sleep(120)")

    def holder(start: int) -> tuple[subprocess.Popen, int]:
        p = subprocess.Popen([sys.executable, "-c", code, str(start)], env=env, stdout=subprocess.PIPE, text=True)
        return p, int(p.stdout.readline())

    first, d1 = holder(ours)
    second, d2 = holder(d1)
    try:
        assert len({ours, d1, d2}) == 3
        first.kill()
        first.wait(30)
        third, d3 = holder(d1)
        third.kill()
        assert d3 == d1
    finally:
        for p in (first, second):
            p.kill()
            p.wait(30)
