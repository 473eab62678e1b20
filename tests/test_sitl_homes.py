"""``formation sitl-homes``: each UAV's SITL start, where it starts in the formation frame."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from formation.scenario import load_scenario
from formation.sitl_homes import sitl_homes
from mavlink_dialect.geodesy import geodetic_to_ned
from tests.support.processes import FORMATION

WEDGE = Path(__file__).resolve().parents[1] / "configs" / "ardupilot-wedge.yaml"


def test_each_home_is_the_uavs_initial_north_east_on_the_ground_along_its_course() -> None:
    scenario = load_scenario(WEDGE)
    home = scenario.home
    homes = dict(sitl_homes(scenario))
    assert sorted(homes) == [1, 2, 3, 4]
    for v in scenario.vehicles:
        lat, lon, alt, heading = (float(x) for x in homes[v.sysid].split(","))
        north, east, down = geodetic_to_ned(lat, lon, alt, home.lat_deg, home.lon_deg, home.alt_m)
        assert north == pytest.approx(v.initial.pos_ned_m[0], abs=0.02)
        assert east == pytest.approx(v.initial.pos_ned_m[1], abs=0.02)
        assert down == pytest.approx(0.0, abs=0.1)  # on the ground, not at -100 m
        assert heading == v.initial.chi_deg


def test_the_command_prints_one_line_per_uav() -> None:
    result = subprocess.run(
        [*FORMATION, "sitl-homes", str(WEDGE)], capture_output=True, text=True, check=True
    )
    lines = result.stdout.splitlines()
    assert [line.split()[0] for line in lines] == ["1", "2", "3", "4"]
    assert lines[0].split()[1].count(",") == 3
