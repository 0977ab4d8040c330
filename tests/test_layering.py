"""No import arrow runs up: each package imports only itself and the layers below it.

The layers (docs/architecture.md), bottom first: the native-build switch; the math and the
CAN database (siblings: neither imports the other); the bus plumbing and timing both nodes
share; the physics and its CAN node; the bench. Every import statement of every module counts,
inside functions and ``TYPE_CHECKING`` blocks too.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYERS: tuple[frozenset[str], ...] = (
    frozenset({"rac_native"}),
    frozenset({"rac_core", "dbc"}),
    frozenset({"canbus"}),
    frozenset({"sim_bus"}),
    frozenset({"bench"}),
)
RANK = {pkg: i for i, layer in enumerate(LAYERS) for pkg in layer}


def _imported_packages(path: Path, package: str) -> set[tuple[str, int]]:
    """(top-level project package, line) of every import in the module at ``path``."""
    found: set[tuple[str, int]] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            names = [package] if node.level else [node.module or ""]
        else:
            continue
        for name in names:
            top = name.split(".")[0]
            if top in RANK:
                found.add((top, node.lineno))
    return found


def test_every_project_package_has_a_layer() -> None:
    packages = {p.parent.name for p in ROOT.glob("*/__init__.py")} - {"tests", "benchmarks"}
    assert packages == set(RANK)


@pytest.mark.parametrize("package", sorted(RANK))
def test_no_import_runs_up_or_sideways(package: str) -> None:
    wrong = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for top, line in _imported_packages(path, package):
            if top != package and RANK[top] >= RANK[package]:
                wrong.append(f"{path.relative_to(ROOT)}:{line} imports {top}")
    assert not wrong, "\n".join(wrong)


def test_the_supervisor_and_the_nodes_plumbing_load_no_codec() -> None:
    """The supervisor names states and faults by the value-table enums alone (no cantools)."""
    code = ("import sys, bench.supervisor, canbus.receive, canbus.rate; "
            "print(sorted(m for m in sys.modules if m.startswith(('cantools', 'dbc.codec'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT, timeout=60)
    assert out.stdout.strip() == "[]"
