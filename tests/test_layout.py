"""The workspace's layout: every package.xml declares exactly the workspace packages its code imports, and no
imports go round in a circle, between packages or between modules.

Every import counts, also the ones inside functions (a lazy import is still a dependency: it fails at run time
instead of at import time). The checker reads the sources (ast, visirl_compute.code_version.imports_of), so it
imports none of the packages it checks. Each check is also run on
a small planted workspace, to show that it fails for the bug it names.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from visirl_compute.code_version import imports_of  # the one import scanner (also: stage keys)

SRC = Path(__file__).resolve().parents[1] / "src"

#: The packages in the order of docs/architecture.md: each may import only packages before it. The ground floor
#: (up to the robot's description) holds no stage of the pipeline.
LAYERS = ["tf2_msgs", "visirl_msgs", "visirl_compute", "visirl_ros", "visirl_ros2cli", "visirl_testing", "visirl_description",
          "visirl_sim", "visirl_perception", "visirl_dynamics", "visirl_planner", "visirl_learning", "visirl_bringup"]


@dataclass
class Package:
    name: str
    root: Path
    exec_depends: set[str] = field(default_factory=set)  # <depend> and <exec_depend>
    test_depends: set[str] = field(default_factory=set)
    modules: dict[str, Path] = field(default_factory=dict)  # dotted module name -> file (the package's code)
    tests: list[Path] = field(default_factory=list)


def read_workspace(src: Path) -> dict[str, Package]:
    """Every package under `src` (a folder with a package.xml), its declared dependencies and its Python files."""
    packages = {}
    for xml in sorted(src.glob("*/package.xml")):
        tree = ET.parse(xml).getroot()
        name = tree.findtext("name").strip()
        pkg = Package(name, xml.parent)
        pkg.exec_depends = {e.text.strip() for tag in ("depend", "exec_depend") for e in tree.iter(tag)}
        pkg.test_depends = {e.text.strip() for e in tree.iter("test_depend")}
        code = xml.parent / name
        for f in sorted(code.rglob("*.py")) if code.is_dir() else []:
            parts = list(f.relative_to(xml.parent).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            pkg.modules[".".join(parts)] = f
        pkg.tests = sorted((xml.parent / "test").rglob("*.py")) if (xml.parent / "test").is_dir() else []
        packages[name] = pkg
    return packages


def package_imports(packages: dict[str, Package]) -> dict[str, tuple[set[str], set[str]]]:
    """Per package: (workspace packages its code imports, workspace packages its tests import), itself left out."""
    out = {}
    for name, pkg in packages.items():
        top = lambda files, mod=None: {i.split(".")[0] for f in files for i in imports_of(f, mod and mod[f])}  # noqa: E731
        inverse = {f: m for m, f in pkg.modules.items()}
        code = {p for p in top(pkg.modules.values(), inverse) if p in packages and p != name}
        tests = {p for p in top(pkg.tests) if p in packages and p != name}
        out[name] = (code, tests)
    return out


def declaration_errors(packages: dict[str, Package]) -> list[str]:
    """What package.xml files get wrong about the workspace: undeclared imports, declared packages never
    imported (exec), test imports declared neither way."""
    errors = []
    for name, (code, tests) in package_imports(packages).items():
        pkg = packages[name]
        declared = {d for d in pkg.exec_depends if d in packages}
        for p in sorted(code - declared):
            errors.append(f"{name}: imports {p} but its package.xml does not declare it")
        for p in sorted(declared - code):
            errors.append(f"{name}: package.xml declares {p} but its code never imports it")
        for p in sorted(tests - declared - {d for d in pkg.test_depends if d in packages}):
            errors.append(f"{name}: its tests import {p}, declared neither as depend nor test_depend")
    return errors


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one node (Tarjan), each sorted: import circles."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def package_graph(packages: dict[str, Package]) -> dict[str, set[str]]:
    return {name: code for name, (code, _tests) in package_imports(packages).items()}


def module_graph(packages: dict[str, Package]) -> dict[str, set[str]]:
    """Module -> the workspace modules it imports (package __init__ modules only when named themselves)."""
    modules = {m: f for pkg in packages.values() for m, f in pkg.modules.items()}
    graph = {}
    for m, f in modules.items():
        graph[m] = {i for i in imports_of(f, m) if i in modules and i != m and not m.startswith(i + ".")}
    return graph


def modules_loaded_by(packages: dict[str, Package], module: str) -> dict[str, set[str]]:
    """What importing `module` runs: every workspace module it loads (its packages' __init__ modules included,
    imports inside functions left out, as they run only when called), each with the third-party top-level
    packages it imports at load time."""
    modules = {m: f for pkg in packages.values() for m, f in pkg.modules.items()}
    loaded: dict[str, set[str]] = {}
    todo = [module]
    while todo:
        name = todo.pop()
        parts = name.split(".")
        for chain in (".".join(parts[:i]) for i in range(1, len(parts) + 1)):  # a.b.c runs a, a.b, a.b.c
            if chain in modules and chain not in loaded:
                found = imports_of(modules[chain], chain, at_import=True)
                loaded[chain] = {i.split(".")[0] for i in found if i.split(".")[0] not in packages}
                todo.extend(i for i in found if i in modules)
    return loaded


def simulator_loaded_by_nodes(packages: dict[str, Package], simulator: str = "visirl_sim") -> list[str]:
    """The node modules (`*_node.py`) outside the simulator's package whose import loads pybullet, each with the
    module that imports it: the robot's nodes must run without the simulator."""
    errors = []
    for name, pkg in sorted(packages.items()):
        for module in sorted(m for m in pkg.modules if m.endswith("_node") and name != simulator):
            culprits = sorted(m for m, third in modules_loaded_by(packages, module).items() if "pybullet" in third)
            if culprits:
                errors.append(f"{module} loads pybullet (through {', '.join(culprits)})")
    return errors


# --- the workspace itself ------------------------------------------------------------------------------------


def test_every_package_xml_declares_exactly_what_its_code_imports():
    packages = read_workspace(SRC)
    assert {"visirl_planner", "visirl_learning", "visirl_bringup", "visirl_ros", "visirl_compute"} <= set(packages)
    assert declaration_errors(packages) == []


def test_no_import_cycles_between_packages_or_modules():
    packages = read_workspace(SRC)
    assert cycles(package_graph(packages)) == []
    assert cycles(module_graph(packages)) == []


def test_no_node_outside_the_simulator_loads_pybullet():
    packages = read_workspace(SRC)
    nodes = [m for name, pkg in packages.items() if name != "visirl_sim" for m in pkg.modules if m.endswith("_node")]
    assert {"visirl_planner.mpc_node", "visirl_learning.agent_node", "visirl_perception.keypoint_node"} <= set(nodes)
    assert simulator_loaded_by_nodes(packages) == []


def test_importing_the_robot_side_nodes_does_not_import_pybullet():
    """The same, measured: a fresh interpreter imports the nodes' modules and pybullet is not among its modules."""
    import subprocess
    import sys

    code = ("import sys, visirl_planner.mpc_node, visirl_learning.agent_node, visirl_perception.keypoint_node; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('pybullet', 'visirl_sim')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_dependencies_point_down_the_stack():
    """The order of docs/architecture.md: a package imports only packages above it in this list."""
    order = LAYERS
    graph = package_graph(read_workspace(SRC))
    assert sorted(graph) == sorted(order)
    for name, deps in graph.items():
        above = set(order[: order.index(name)])
        assert deps <= above, f"{name} imports {sorted(deps - above)}, which sit below it"
    ground = set(order[: order.index("visirl_description") + 1])
    for name in ground:  # the ground floor (messages, helpers, tools, the robot's description) imports no stage
        assert graph.get(name, set()) <= ground, f"{name} imports {sorted(graph[name] - ground)}"


# --- planted workspaces: the checks fail for the bugs they name -------------------------------------------


def _plant(tmp: Path, name: str, deps: list[str], files: dict[str, str], tests: dict[str, str] | None = None,
           test_deps: list[str] = ()) -> None:
    root = tmp / name
    (root / name).mkdir(parents=True)
    xml = "".join(f"<exec_depend>{d}</exec_depend>" for d in deps)
    xml += "".join(f"<test_depend>{d}</test_depend>" for d in test_deps)
    (root / "package.xml").write_text(f'<?xml version="1.0"?><package format="3"><name>{name}</name>{xml}</package>')
    for rel, text in files.items():
        (root / name / rel).write_text(text)
    for rel, text in (tests or {}).items():
        (root / "test").mkdir(exist_ok=True)
        (root / "test" / rel).write_text(text)


def test_a_planted_undeclared_import_is_found(tmp_path):
    _plant(tmp_path, "pkg_a", ["rclpy"], {"__init__.py": "", "core.py": "import numpy\n"})
    _plant(tmp_path, "pkg_b", ["pkg_a"], {"__init__.py": "", "x.py": "from pkg_a.core import numpy\n",
                                          "y.py": "def f():\n    import pkg_c.thing  # lazy, still a dependency\n"})
    _plant(tmp_path, "pkg_c", [], {"__init__.py": "", "thing.py": ""},
           tests={"test_t.py": "from pkg_a import core\n"})
    errors = declaration_errors(read_workspace(tmp_path))
    assert errors == ["pkg_b: imports pkg_c but its package.xml does not declare it",
                      "pkg_c: its tests import pkg_a, declared neither as depend nor test_depend"]
    # declared but never imported is an error too; declared as a test dependency is fine
    _plant(tmp_path, "pkg_d", ["pkg_a"], {"__init__.py": ""}, tests={"test_d.py": "import pkg_c\n"},
           test_deps=["pkg_c"])
    assert "pkg_d: package.xml declares pkg_a but its code never imports it" in declaration_errors(
        read_workspace(tmp_path))
    assert not [e for e in declaration_errors(read_workspace(tmp_path)) if "pkg_d: its tests" in e]


def test_a_planted_cycle_is_found(tmp_path):
    # modules: costs -> task_frame -> costs (the cycle this layout removed); packages: p -> q -> p
    _plant(tmp_path, "p", ["q"], {"__init__.py": "", "costs.py": "from p import task_frame\n",
                                  "task_frame.py": "from p.costs import Cost\n", "other.py": "from q import m\n"})
    _plant(tmp_path, "q", ["p"], {"__init__.py": "", "m.py": "def f():\n    from p.other import g\n"})
    packages = read_workspace(tmp_path)
    assert declaration_errors(packages) == []
    assert cycles(package_graph(packages)) == [["p", "q"]]
    assert cycles(module_graph(packages)) == [["p.costs", "p.task_frame"], ["p.other", "q.m"]]
    # relative imports resolve to the same modules
    (tmp_path / "p" / "p" / "costs.py").write_text("from . import task_frame\n")
    assert ["p.costs", "p.task_frame"] in cycles(module_graph(read_workspace(tmp_path)))


def test_a_planted_pybullet_import_in_a_node_module_is_found(tmp_path):
    _plant(tmp_path, "sim", [], {"__init__.py": "import pybullet\n", "robot.py": "", "sim_node.py": "import pybullet\n"})
    _plant(tmp_path, "desc", [], {"__init__.py": "", "panda.py": "import numpy\n"})
    _plant(tmp_path, "planner", ["desc", "sim"], {
        "__init__.py": "", "mpc_node.py": "from planner import mpc\n",
        "mpc.py": "from desc.panda import X\n\ndef later():\n    import sim.robot  # runs only when called\n"})
    packages = read_workspace(tmp_path)
    assert simulator_loaded_by_nodes(packages, simulator="sim") == []  # the simulator's own node may
    # a module-level import of the simulator's package runs its __init__, which loads pybullet
    (tmp_path / "planner" / "planner" / "mpc.py").write_text("from desc.panda import X\nfrom sim.robot import Y\n")
    assert simulator_loaded_by_nodes(read_workspace(tmp_path), simulator="sim") == [
        "planner.mpc_node loads pybullet (through sim)"]
    # ... and so does a plain `import pybullet` under `if` in the node module itself
    (tmp_path / "planner" / "planner" / "mpc.py").write_text("")
    (tmp_path / "planner" / "planner" / "mpc_node.py").write_text("import os\nif os.name:\n    import pybullet\n")
    assert simulator_loaded_by_nodes(read_workspace(tmp_path), simulator="sim") == [
        "planner.mpc_node loads pybullet (through planner.mpc_node)"]


@pytest.mark.parametrize("graph,expected", [({"a": {"b"}, "b": {"c"}, "c": set()}, []),
                                            ({"a": {"b"}, "b": {"c"}, "c": {"a"}}, [["a", "b", "c"]])])
def test_cycle_finder(graph, expected):
    assert cycles(graph) == expected
