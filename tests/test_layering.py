"""The flight code never imports the simulator; the wire contract imports neither."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def imported_modules(package: str) -> set[str]:
    names: set[str] = set()
    for path in (ROOT / package).rglob("*.py"):
        if "generated" in path.parts:
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module)
    return names


@pytest.mark.parametrize(
    ("package", "forbidden"),
    [
        ("companion", ("sitl_plant", "formation")),
        ("sitl_plant", ("companion", "formation")),
        ("mavlink_dialect", ("companion", "sitl_plant", "formation")),
    ],
)
def test_package_does_not_import(package: str, forbidden: tuple[str, ...]) -> None:
    bad = {m for m in imported_modules(package) if m.split(".")[0] in forbidden}
    assert not bad, f"{package} imports {sorted(bad)}"


def test_a_running_companion_loads_no_simulator_code() -> None:
    code = (
        "import sys, companion.runner, companion.core, formation.cli;"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'sitl_plant'))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
