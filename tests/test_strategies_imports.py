"""The modules of seerl.strategies import one way: each imports alone, and their graph is a DAG."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import seerl.strategies

PACKAGE = Path(seerl.strategies.__file__).parent
MODULES = sorted(p.stem for p in PACKAGE.glob("*.py") if p.stem != "__init__")


def _package_imports(module: str) -> set[str]:
    """The modules of seerl.strategies that `module` imports (anywhere in its body)."""
    tree = ast.parse((PACKAGE / f"{module}.py").read_text())
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level:  # `from .checks import x`
            found |= {node.module.split(".")[0]} if node.module else {a.name for a in node.names}
            continue
        if isinstance(node, ast.ImportFrom):
            names = [node.module or ""]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        for parts in (name.split(".") for name in names):
            if parts[:2] == ["seerl", "strategies"]:
                # `from seerl.strategies import x` runs __init__, which imports every module
                found.add(parts[2] if len(parts) > 2 else "__init__")
    return found


def test_modules_found() -> None:
    assert {"strategy", "checks", "kernels", "aggregation", "agreement"} <= set(MODULES)


def test_import_graph_is_a_dag() -> None:
    graph = {m: _package_imports(m) for m in MODULES}
    for module, imported in graph.items():
        assert "__init__" not in imported, f"{module} imports the package's __init__"
        assert imported <= set(MODULES), f"{module} imports unknown {imported - set(MODULES)}"
    # Kahn's algorithm: a module is placed once everything it imports is placed.
    placed: list[str] = []
    left = dict(graph)
    while left:
        ready = sorted(m for m, deps in left.items() if deps <= set(placed))
        assert ready, f"import cycle among {sorted(left)}: {left}"
        placed += ready
        for m in ready:
            del left[m]


def test_checks_do_not_import_the_kernels() -> None:
    assert "kernels" not in _package_imports("checks")
    assert "aggregation" not in _package_imports("checks")


@pytest.mark.parametrize("module", MODULES)
def test_each_module_imports_alone(module: str) -> None:
    code = f"import seerl.strategies.{module}"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def test_public_api() -> None:
    for name in seerl.strategies.__all__:
        assert hasattr(seerl.strategies, name), name
    assert {
        "aggregate",
        "aggregate_batch",
        "aggregate_checked",
        "STRATEGIES",
        "strategies_for",
        "get_strategy",
        "Strategy",
        "Context",
    } <= set(seerl.strategies.__all__)
