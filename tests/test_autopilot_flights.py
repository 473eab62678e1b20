"""The formation flown by emulated ArduPlanes and PX4 fixed-wings, as processes in lockstep.

Each companion speaks its vehicle's profile (``companion/outputs``): ArduPlane
GUIDED (SET_ATTITUDE_TARGET roll, GUIDED_CHANGE_SPEED / _ALTITUDE) or PX4
offboard (position, velocity, acceleration). What the issue asks: case 1 on
each profile settles (1 m) within 10 s with RMS <= 0.3 m over the last 10 s,
and the wedge at a real aircraft's scale keeps every follower within 5 m of its
slot for the last 20 s of 120 s.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from formation.inmemory import InMemoryFormation
from formation.metrics import position_errors
from formation.run_records import read_companion_stats, read_truth
from formation.scenario import load_scenario
from sitl_plant.core import TRUTH_COLUMNS
from sitl_plant.records import format_truth_row
from tests.support.autopilot_figures import assert_profile_figures
from tests.support.formation_run import run_all_to_end
from tests.support.scenarios import scenario_dict

pytestmark = pytest.mark.processes


def json_of(path: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads(path.read_text())
    return data


def in_memory_truth(run_dir: Path) -> bytes:
    formation = InMemoryFormation.from_scenario(load_scenario(run_dir / "scenario.yaml"))
    formation.run()
    rows = "".join(map(format_truth_row, formation.plant.truth_rows))
    return (",".join(TRUTH_COLUMNS) + "\n" + rows).encode()


FLOWN = ("case1-ardupilot", "case1-px4", "ardupilot-wedge")


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, int, str]]:
    """``formation run configs/NAME.yaml`` of each of the module's flights to its end,
    side by side (lockstep: the load changes nothing)."""
    tmp = tmp_path_factory.mktemp("flights")
    runs = [(scenario_dict(name), name, "--no-plots") for name in FLOWN]
    return dict(zip(FLOWN, run_all_to_end(tmp, runs, at_once=3), strict=True))


def fly(
    flights: dict[str, tuple[Path, int, str]], name: str
) -> tuple[Path, dict[str, Any], dict[str, Any]]:
    """The flight of ``configs/NAME.yaml``; its figures are the README's."""
    out, code, output = flights[name]
    assert code == 0, output
    metrics = json_of(out / "metrics.json")
    assert_profile_figures(name, metrics, load_scenario(out / "scenario.yaml"))
    return out, metrics, json_of(out / "counters.json")


def test_case1_on_emulated_arduplanes_settles_and_holds_the_formation(
    flights: dict[str, tuple[Path, int, str]],
) -> None:
    out, metrics, counters = fly(flights, "case1-ardupilot")
    assert metrics["settle_threshold_m"] == 1.0
    for v in metrics["vehicles"]:
        assert v["settling_time_s"] is not None and v["settling_time_s"] <= 10.0, v
        assert v["rms_error_last_10s_m"] <= 0.3, v
        assert v["setpoints_received"] == 3000, v  # the roll targets
    for sysid, vehicle in counters["vehicles"].items():
        # Every step answered with a roll target, every speed/height command accepted,
        # nothing the emulated ArduPlane would ignore, never the generic setpoint.
        assert vehicle["attitude_targets_accepted"] == 3000, sysid
        assert vehicle["setpoints_accepted"] == 0, sysid
        assert vehicle["ignored"] == {}, sysid
        assert vehicle["lockstep_misses"] == 0, sysid
        results = {k.split(":")[1] for k in vehicle["commands"] if k.startswith("4300")}
        assert results == {"0"}, vehicle["commands"]  # MAV_RESULT_ACCEPTED only
        assert sum(n for k, n in vehicle["commands"].items() if k.startswith("4300")) > 20
    truth = (out / "truth.csv").read_text().splitlines()
    assert {row.rsplit(",", 2)[1] for row in truth[1:]} == {"GUIDED"}
    assert (out / "truth.csv").read_bytes() == in_memory_truth(out)  # deterministic


def test_case1_on_emulated_px4_fixed_wings_settles_and_holds_the_formation(
    flights: dict[str, tuple[Path, int, str]],
) -> None:
    out, metrics, counters = fly(flights, "case1-px4")
    for v in metrics["vehicles"]:
        assert v["settling_time_s"] is not None and v["settling_time_s"] <= 10.0, v
        assert v["rms_error_last_10s_m"] <= 0.3, v
    for sysid, vehicle in counters["vehicles"].items():
        assert vehicle["setpoints_accepted"] == 3000, sysid  # type_mask 3072, LOCAL_NED
        assert vehicle["setpoints_refused"] == {}, sysid
        assert vehicle["ignored"] == {}, sysid
    truth = (out / "truth.csv").read_text().splitlines()
    assert {row.rsplit(",", 2)[1] for row in truth[1:]} == {"OFFBOARD"}
    for sysid, stats in read_companion_stats(out, (1, 2, 3, 4)).items():
        # The speed channel: FW_AIRSPD_TRIM written at most at 10 Hz, every write echoed.
        trim = stats["fw_airspd_trim"]
        assert 30 < trim["sent"] <= 300, sysid
        assert trim["sent"] - 1 <= trim.get("echoes", 0) <= trim["sent"], sysid


def test_the_ardupilot_wedge_keeps_every_follower_within_5_m_for_the_last_20_s(
    flights: dict[str, tuple[Path, int, str]],
) -> None:
    out, _, counters = fly(flights, "ardupilot-wedge")
    scenario = load_scenario(out / "scenario.yaml")
    assert scenario.duration_s == 120.0
    errors = position_errors(scenario, read_truth(out / "truth.csv"))
    for v in scenario.vehicles:
        series = errors[v.sysid]
        last = series.t_s >= scenario.duration_s - 20.0
        assert last.sum() == 1000  # 20 s at 50 Hz
        worst = float(np.max(series.error_m[last]))
        assert worst <= 5.0, (v.sysid, worst)
    for vehicle in counters["vehicles"].values():
        assert vehicle["ignored"] == {}
        assert all(k.endswith(":0") for k in vehicle["commands"] if k.startswith("4300"))
