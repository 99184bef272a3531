"""A version of the code a job runs: one hash of the source of the given modules and of every workspace module
they import, directly or not (imports inside functions included). Pipeline stage keys include it, so a fix to
the planner re-runs the evaluations instead of reusing cached ones. No module is imported to find them: files
are located with importlib's finder and read with ast."""

from __future__ import annotations

import ast
import hashlib
import importlib.util
from pathlib import Path

PREFIX = "visirl_"
"""Only modules of the workspace (visirl_*) count; third-party code is pinned by requirements.txt."""


def _file_of(name: str) -> Path | None:
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError, AttributeError):
        return None
    if spec is None or not spec.origin or not spec.origin.endswith(".py"):
        return None
    return Path(spec.origin)


def _import_time_nodes(body: list) -> list:
    """The statements of `body` that run when the module is imported: not those inside functions (nor lambdas);
    class bodies and if / try / with / for blocks do run."""
    out = []
    for node in body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        out.append(node)
        for field in ("body", "orelse", "finalbody", "handlers"):
            out.extend(_import_time_nodes(getattr(node, field, []) or []))
        if isinstance(node, ast.ExceptHandler):
            out.extend(_import_time_nodes(node.body))
    return out


def imports_of(path: Path, module: str | None = None, at_import: bool = False) -> set[str]:
    """Dotted names that the file `path` imports anywhere in it (top level or inside functions; with `at_import`,
    only the imports that run when the module itself is imported); relative imports are resolved against `module`,
    the file's own dotted name (skipped without it). `from a.b import c` gives a.b and a.b.c (c may be a module or
    a name: the caller keeps what exists)."""
    tree = ast.parse(path.read_text(), str(path))
    nodes = _import_time_nodes(tree.body) if at_import else ast.walk(tree)
    found: set[str] = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                if module is None:
                    continue
                package = module if path.name == "__init__.py" else module.rpartition(".")[0]
                parts = package.split(".")
                prefix = ".".join(parts[: len(parts) - node.level + 1] + ([node.module] if node.module else []))
            else:
                prefix = node.module or ""
            found.add(prefix)
            found.update(f"{prefix}.{a.name}" for a in node.names)
    return found


def module_closure(*modules: str) -> dict[str, Path]:
    """Every workspace module that `modules` import, transitively, with its source file (themselves included)."""
    seen: dict[str, Path] = {}
    todo = list(modules)
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        path = _file_of(name)
        if path is None:
            continue  # a name imported from a module, not a module
        seen[name] = path
        todo.extend({i for i in imports_of(path, name) if i.startswith(PREFIX)} - set(seen))
    return seen


def code_version(*modules: str) -> str:
    """16 hex digits over the names and sources of module_closure(*modules)."""
    h = hashlib.sha1()
    for name, path in sorted(module_closure(*modules).items()):
        h.update(name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()[:16]
