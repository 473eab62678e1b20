"""The project's wheel, as a docker image or any non-editable install gets it: every
package of the source tree in it, and the dialect's XML."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

from tests.support.source_tree import PACKAGES as TOP
from tests.support.source_tree import REPO, clean_copy


def test_the_wheel_holds_every_package_of_the_source_tree(tmp_path: Path) -> None:
    built = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps",
         "--wheel-dir", str(tmp_path), str(clean_copy(tmp_path / "src"))],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert built.returncode == 0, built.stdout + built.stderr
    (wheel,) = tmp_path.glob("formation_sitl-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    packages = sorted(
        init.parent.relative_to(REPO).as_posix()
        for top in TOP
        for init in (REPO / top).rglob("__init__.py")
    )
    assert "companion/outputs" in packages
    missing = [p for p in packages if f"{p}/__init__.py" not in names]
    assert not missing, f"not in the wheel: {missing} (pyproject.toml, packages.find)"
    assert "mavlink_dialect/formation.xml" in names
    modules = [p.relative_to(REPO).as_posix() for top in TOP for p in (REPO / top).rglob("*.py")]
    assert not [m for m in modules if m not in names]
