"""The one --ros-args encoder: what rcl would read back from each value, for the node commands of launch files and
for the nodes that evaluations, recordings and benches start (the second used an encoder of its own that left
empty and YAML-like strings unquoted)."""

import pytest
import yaml

from visirl_ros.ros_args import node_ros_args, param_text, ros_args


@pytest.mark.parametrize("value,text", [
    ("", "''"), ("a:b", "'a:b'"), (" padded", "' padded'"), ("it's [x]", "'it''s [x]'"), ("plain", "plain"),
    (True, "true"), (False, "false"), (3, "3"), (0.25, "0.25"), (["x", "y"], "[x,y]"), ((1, 0.5), "[1.0,0.5]"),
    ([1, 2], "[1,2]"), ([True, False], "[true,false]"),
])
def test_param_text(value, text):
    assert param_text(value) == text


@pytest.mark.parametrize("value", ["", "a:b", "{x: 1}", "#", " padded", "x,y", 0.5, 7, True, [0.1, 0.2], [1, 0.5]])
def test_rcl_reads_back_what_was_meant(value):
    """rcl parses `-p name:=text` as a YAML value: the round trip gives the value (lists of numbers as floats)."""
    (arg,) = [a for a in ros_args({"p": value}) if a.startswith("p:=")]
    back = yaml.safe_load(arg[len("p:="):])
    want = [float(x) for x in value] if isinstance(value, list) and any(isinstance(x, float) for x in value) else value
    assert back == want


def test_ros_args_and_node_ros_args_encode_parameters_alike():
    params = {"empty": "", "colon": "a:b", "list": ["x", "y"], "n": 2}
    assert ros_args(params) == ["--ros-args", "-p", "empty:=''", "-p", "colon:='a:b'", "-p", "list:=[x,y]", "-p", "n:=2"]
    full = node_ros_args("n", "ns", params, ["f.yaml"], [("/a", "/b")])
    assert full == ["--ros-args", "-r", "__node:=n", "-r", "__ns:=/ns", "--params-file", "f.yaml",
                    *ros_args(params)[1:], "-r", "/a:=/b"]
