"""``formation tlog``: the MAVLink log as text, the formation dialect included."""

from __future__ import annotations

import subprocess
from pathlib import Path

from formation.inmemory import InMemoryFormation
from formation.scenario import load_scenario
from tests.support.processes import FORMATION

CASE1 = Path(__file__).resolve().parents[1] / "configs" / "case1.yaml"


def test_formation_frames_are_shown_by_name_with_their_fields(tmp_path: Path) -> None:
    formation = InMemoryFormation.from_scenario(load_scenario(CASE1, {"duration_s": 0.05}))
    formation.run()
    tlog = tmp_path / "telemetry.tlog"
    tlog.write_bytes(b"".join(formation.plant.tlog) + b"\x00\x01")  # and a cut-off record
    result = subprocess.run(
        [*FORMATION, "tlog", str(tmp_path), "--types", "FORMATION_STATUS"],
        capture_output=True, text=True, check=True, timeout=60,
    )  # fmt: skip
    lines = result.stdout.splitlines()
    statuses = [line for line in lines if " FORMATION_STATUS (" in line]
    assert len(statuses) == 4 * 5  # four companions, five steps
    assert statuses[0].split()[0] == "0.000"
    assert "(2:191)" in result.stdout and "reference_sysid: 1" in result.stdout
    assert lines[-1] == "# 2 bytes at the end not read"


def test_an_unknown_type_is_a_one_line_error(tmp_path: Path) -> None:
    (tmp_path / "x.tlog").write_bytes(b"")
    result = subprocess.run(
        [*FORMATION, "tlog", str(tmp_path / "x.tlog"), "--types", "NO_SUCH"],
        capture_output=True, text=True, check=False, timeout=60,
    )  # fmt: skip
    assert result.returncode == 2
    assert result.stderr == "formation tlog: --types: no message NO_SUCH in the formation dialect\n"
