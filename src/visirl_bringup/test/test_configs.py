"""The parameter files in visirl_bringup/config stay in step with what they configure."""

import ast
import dataclasses
import importlib
from pathlib import Path

import pytest
import yaml

CONFIG = Path(__file__).resolve().parents[1] / "config"


def declared_parameters(module_name: str) -> set[str]:
    """The parameters a node module declares, read from its code: every `declare(self, "name", ...)` and every
    field of the config classes passed to `declare_config(self, Cls[, prefix])`."""
    module = importlib.import_module(module_name)
    tree = ast.parse(Path(module.__file__).read_text())
    imported = {a.asname or a.name: node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)
                for a in node.names}  # the config classes may be imported inside a method
    names: set[str] = set()
    for call in ast.walk(tree):
        if not (isinstance(call, ast.Call) and isinstance(call.func, ast.Name)):
            continue
        args = call.args
        if call.func.id == "declare" and len(args) >= 2 and isinstance(args[1], ast.Constant):
            names.add(args[1].value)
        elif call.func.id == "declare_config" and len(args) >= 2 and isinstance(args[1], ast.Name):
            prefix = args[2].value if len(args) > 2 and isinstance(args[2], ast.Constant) else ""
            cls = getattr(importlib.import_module(imported[args[1].id]) if args[1].id in imported else module,
                          args[1].id)
            names |= {prefix + f.name for f in dataclasses.fields(cls)}
    return names


@pytest.mark.parametrize("node,module", [("mpc_node", "visirl_planner.mpc_node"),
                                         ("trainer_node", "visirl_learning.trainer_node")])
def test_the_params_file_names_only_declared_parameters(node, module):
    """config/planner.yaml names only parameters the node declares (a typo there would be ignored)."""
    data = yaml.safe_load((CONFIG / "planner.yaml").read_text())
    declared = declared_parameters(module)
    assert len(declared) > 10, declared  # the reader found the node's declarations
    unknown = set(data[node]["ros__parameters"]) - declared - {"use_sim_time"}
    assert not unknown, f"{node}: planner.yaml sets undeclared parameter(s) {sorted(unknown)}"


def test_the_declaration_reader_sees_a_planted_typo():
    """The check above fails for a key the node does not declare (here: a misspelt MpcConfig field)."""
    declared = declared_parameters("visirl_planner.mpc_node")
    assert {"dynamics", "goal", "horizon", "iterations"} <= declared and "iteratons" not in declared
