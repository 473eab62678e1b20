"""Issue 13's configuration and metrics: what is refused, and where a turned slot is."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from companion.config import CompanionConfig, FormationSlotConfig
from formation.config_loading import ConfigError
from formation.metrics import position_errors
from formation.run_records import truth_from_rows
from formation.scenario import companion_config, load_scenario
from tests.support.scenarios import scenario_dict, write_scenario


def test_auto_needs_one_offset_frame_for_every_follower(tmp_path: Path) -> None:
    data = scenario_dict("wedge-turn")
    data["vehicles"][3]["offset_frame"] = "ned"
    with pytest.raises(ConfigError, match=r"vehicles\[3\]\.offset_frame: .*one offset_frame"):
        load_scenario(write_scenario(tmp_path, data))
    # Fixed references may mix frames.
    data["vehicle_defaults"]["reference_selection"] = "fixed"
    load_scenario(write_scenario(tmp_path, data))


def test_a_companion_with_auto_needs_the_formation_that_holds_it() -> None:
    base = {"sysid": 2, "role": "follower", "reference_sysid": 1, "offset_ned_m": (-2, 2, 0)}
    slots = (
        FormationSlotConfig(sysid=1),
        FormationSlotConfig(sysid=2, reference_sysid=1, offset_ned_m=(-2, 2, 0)),
    )
    CompanionConfig(**base, reference_selection="auto", formation=slots)
    with pytest.raises(ValueError, match="needs formation"):
        CompanionConfig(**base, reference_selection="auto")
    with pytest.raises(ValueError, match="differs"):
        CompanionConfig(
            **{**base, "offset_ned_m": (-3, 2, 0)}, reference_selection="auto", formation=slots
        )
    cycle = (
        *slots,
        FormationSlotConfig(sysid=3, reference_sysid=4),
        FormationSlotConfig(sysid=4, reference_sysid=3),
    )
    with pytest.raises(ValueError, match="cycle"):
        CompanionConfig(**base, reference_selection="auto", formation=cycle)


def test_the_scenario_gives_each_auto_companion_the_whole_formation() -> None:
    scenario = load_scenario(Path(__file__).resolve().parents[1] / "configs" / "wedge-turn.yaml")
    config = companion_config(scenario, 4, lockstep=True)
    assert config.reference_selection == "auto" and config.offset_frame == "reference_velocity"
    assert [s.sysid for s in config.formation] == [1, 2, 3, 4, 5, 6]
    assert config.offset_course_filter_s == scenario.offset_course_filter_s
    fixed = load_scenario(Path(__file__).resolve().parents[1] / "configs" / "case3.yaml")
    assert companion_config(fixed, 4, lockstep=True).formation == ()


def test_a_turned_slot_is_measured_from_the_references_filtered_course(tmp_path: Path) -> None:
    """The leader flies east (course 90 deg) from the first step; UAV 2, 2 m behind and
    1 m right in the leader's course frame, sits 2 m west and 1 m south of it: no
    error. Read with NED offsets (2 m south, 1 m east of the leader) it is sqrt(10) m off."""
    data = scenario_dict("case1", duration_s=1.0)
    data["offset_course_filter_s"] = 0.0
    data["vehicles"] = [
        {
            "sysid": 1,
            "role": "leader",
            "initial": {"pos_ned_m": [0, 0, 0], "v_m_s": 1, "chi_deg": 90},
        },
        {
            "sysid": 2,
            "reference_sysid": 1,
            "offset_ned_m": [-2.0, 1.0, 0.0],
            "offset_frame": "reference_velocity",
            "initial": {"pos_ned_m": [0, 0, 0], "v_m_s": 1, "chi_deg": 90},
        },
    ]
    scenario = load_scenario(write_scenario(tmp_path, data))
    rows = []
    for k in range(5):
        t = k * 0.01
        rows.append((t, 1, 0.0, t, 0.0, 1.0, math.pi / 2, 0.0, 0.0, 0.0, 0.0, "OFFBOARD", 1))
        rows.append((t, 2, -1.0, t - 2.0, 0.0, 1.0, math.pi / 2, 0.0, 0.0, 0.0, 0.0, "OFFBOARD", 1))
    errors = position_errors(scenario, truth_from_rows(rows))
    assert np.max(errors[2].error_m) == pytest.approx(0.0, abs=1e-12)
    data["vehicles"][1]["offset_frame"] = "ned"
    errors = position_errors(load_scenario(write_scenario(tmp_path, data)), truth_from_rows(rows))
    assert errors[2].error_m == pytest.approx(np.full(5, math.sqrt(10.0)))
