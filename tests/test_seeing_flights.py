"""Issue 13's flights: forward cameras, occlusion, offsets that turn with the reference and
automatic reference selection, ``formation run`` over processes (lockstep), plus a
tempting topology flown in memory."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from formation.inmemory import InMemoryFormation
from formation.metrics import position_errors
from formation.run_records import read_statuses, read_truth, truth_from_rows
from formation.scenario import load_scenario
from sitl_plant.records import TLOG_FILE
from tests.support.formation_run import run_all_to_end
from tests.support.scenarios import CONFIGS, scenario_dict, write_scenario

pytestmark = pytest.mark.processes

SWITCHES_PER_MINUTE = 6
""""No more than a few switches per UAV per minute"."""


FLOWN = ("case3-forward", "case3-forward-auto", "wedge-turn")


def flown(run: tuple[Path, int, str]) -> tuple[Path, dict[str, Any]]:
    out, code, output = run
    assert code == 0, output
    return out, json.loads((out / "metrics.json").read_text())


def followers(metrics: dict[str, Any]) -> list[dict[str, Any]]:
    return [v for v in metrics["vehicles"] if v["role"] == "follower"]


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, int, str]]:
    """The module's lockstep flights, side by side (the load changes nothing)."""
    tmp = tmp_path_factory.mktemp("flights")
    runs = [(scenario_dict(name), name, "--no-plots") for name in FLOWN]
    return dict(zip(FLOWN, run_all_to_end(tmp, runs, at_once=3), strict=True))


@pytest.fixture(scope="module")
def forward(
    flights: dict[str, tuple[Path, int, str]],
) -> dict[str, tuple[Path, dict[str, Any]]]:
    return {name: flown(flights[name]) for name in ("case3-forward", "case3-forward-auto")}


README_FIGURES: dict[str, dict[int, tuple[float | None, float, float, int]]] = {
    "case3-forward": {
        2: (1.72, 0.149739, 0.0, 0),
        3: (2.74, 0.152845, 0.78, 0),
        4: (None, 56.0747, 28.06, 0),
        5: (1.81, 0.329652, 0.0, 0),
        6: (2.9, 0.328069, 0.11, 0),
        7: (1.84, 0.457957, 0.0, 0),
        8: (None, 55.3244, 28.28, 0),
    },
    "case3-forward-auto": {
        2: (1.72, 0.146378, 0.0, 0),
        3: (2.74, 0.153401, 0.78, 0),
        4: (6.93, 0.298469, 1.16, 2),
        5: (1.81, 0.313394, 0.0, 0),
        6: (2.9, 0.294492, 0.0, 0),
        7: (1.84, 0.441478, 0.0, 0),
        8: (8.93, 0.438337, 2.33, 2),
    },
}
"""The README's table (lockstep, seed 0): settle s, final error m, unseen s, switches."""


def test_the_readme_figures(forward: dict[str, tuple[Path, dict[str, Any]]]) -> None:
    for name, figures in README_FIGURES.items():
        vehicles = {v["sysid"]: v for v in followers(forward[name][1])}
        for sysid, (settle_s, final_m, unseen_s, switches) in figures.items():
            v, where = vehicles[sysid], f"{name} UAV {sysid}"
            if settle_s is None:
                assert v["settling_time_s"] is None, where
            else:
                assert v["settling_time_s"] == pytest.approx(settle_s, abs=0.011), where
            assert v["final_error_m"] == pytest.approx(final_m, rel=1e-3), where
            assert v["time_unseen_s"] == pytest.approx(unseen_s, abs=0.011), where
            assert v["reference_switches"] == switches, where


def test_with_auto_every_uav_settles_within_10_s_and_stays(
    forward: dict[str, tuple[Path, dict[str, Any]]],
) -> None:
    out, metrics = forward["case3-forward-auto"]
    duration_min = load_scenario(out / "scenario.yaml").duration_s / 60.0
    for v in followers(metrics):
        # settling_time_s: below 1 m from then to the end.
        assert v["settling_time_s"] is not None and v["settling_time_s"] <= 10.0, v
        assert v["reference_switches"] <= SWITCHES_PER_MINUTE * duration_min, v
    # Switches are counted on the wire (FORMATION_STATUS) and logged by the companion
    # with their times; the two agree.
    for v in followers(metrics):
        stats = json.loads((out / f"companion-{v['sysid']}.json").read_text())
        log = stats["reference_switch_log"]
        assert len(log) == v["reference_switches"], v["sysid"]
        times = [s["t_s"] for s in log]
        assert times == sorted(times)
        assert sum(v["time_per_reference_s"].values()) == pytest.approx(30.0, abs=0.02)
    assert any(v["reference_switches"] > 0 for v in followers(metrics))


def test_fixed_references_lose_uavs_that_auto_brings_back(
    forward: dict[str, tuple[Path, dict[str, Any]]],
) -> None:
    """The README's comparison: with fixed references some UAVs lose their reference
    for good (they never settle); with auto none does, and a UAV that switches flies
    without its designated reference for part of the run."""
    _, fixed = forward["case3-forward"]
    _, auto = forward["case3-forward-auto"]
    lost = [v["sysid"] for v in followers(fixed) if v["settling_time_s"] is None]
    assert lost, "the forward camera should cost fixed references a UAV"
    by_sysid = {v["sysid"]: v for v in followers(auto)}
    for sysid in lost:
        assert by_sysid[sysid]["settling_time_s"] is not None
        assert by_sysid[sysid]["reference_switches"] >= 1
        assert len(by_sysid[sysid]["time_per_reference_s"]) >= 2
    for v in followers(fixed):
        assert v["reference_switches"] == 0 and list(v["time_per_reference_s"]) == [
            str(v["reference_sysid"])
        ]


def test_the_wedge_holds_through_every_turn(flights: dict[str, tuple[Path, int, str]]) -> None:
    out, metrics = flown(flights["wedge-turn"])
    scenario = load_scenario(out / "scenario.yaml")
    errors = position_errors(scenario, read_truth(out / "truth.csv"))
    # The path swings its course by 90 degrees three times (and starts a fourth): a turn
    # is where the leader's course rate is above half its peak, after the start's
    # manoeuvre (the first 2 s).
    leader = read_truth(out / "truth.csv").vehicles[1]
    chi = np.degrees(leader.chi_rad)
    assert chi.max() > 40 and chi.min() < -40
    rate = np.abs(np.gradient(np.unwrap(leader.chi_rad), leader.t_s))
    rate[leader.t_s < 2.0] = 0.0
    turning = np.concatenate(([0], (rate > 0.5 * rate.max()).astype(int), [0]))
    edges = np.flatnonzero(np.diff(turning))  # starts and ends, alternately
    starts, ends = edges[::2], edges[1::2]
    turns = [(leader.t_s[a], leader.t_s[b - 1]) for a, b in zip(starts, ends, strict=True)]
    assert len(turns) >= 3, turns
    for v in followers(metrics):
        e = errors[v["sysid"]]
        after = e.t_s >= 10.0
        assert np.mean(e.error_m[after] < 1.0) >= 0.9, v["sysid"]
        for start, end in turns:  # "through every turn": each one on its own
            inside = (e.t_s >= start) & (e.t_s <= end)
            assert inside.any() and np.mean(e.error_m[inside] < 1.0) >= 0.9, (v["sysid"], start)
        # The README's figures: within 0.05 m RMS over the last 10 s, below 1 m from
        # 0.95 s on (UAV 3 starts 1.08 m from its slot).
        assert v["rms_error_last_10s_m"] <= 0.05, v
        assert np.all(e.error_m[e.t_s >= 0.95] < 1.0), v["sysid"]
    counters = json.loads((out / "counters.json").read_text())
    plant = counters.get("plant", counters)
    assert plant["camera_occluded"] == 13_852  # UAV 4 sees the leader behind UAV 2
    statuses = read_statuses(out / TLOG_FILE)
    for sysid in range(2, 7):  # every follower's reference in use, on the wire
        refs = set(statuses[sysid].reference_sysid.tolist())
        assert refs and refs <= {1, 2, 3, 4, 5, 6} - {sysid}, sysid


def test_a_uav_never_selects_one_of_its_own_followers(tmp_path: Path) -> None:
    """UAV 2 flies 3 m ahead of the leader, so its forward camera never sees it; its own
    follower 3 flies 3 m ahead of it, in full view, the nearest UAV it sees; UAV 4, a
    sibling (follows the leader) of larger system id, flies in view too. UAV 2 may
    follow neither: it stays on the leader, out of sight, and never switches."""
    data = scenario_dict(
        "case1",
        duration_s=6.0,
        camera={
            "fov_azimuth_half_deg": 60.0,
            "fov_elevation_half_deg": 40.0,
            "range_min_m": 0.3,
            "range_max_m": 30.0,
        },
        vehicle_defaults={"reference_selection": "auto"},
        vehicles=[
            {
                "sysid": 1,
                "role": "leader",
                "initial": {"pos_ned_m": [0, 0, 0], "v_m_s": 1.0, "chi_deg": 45},
            },
            {
                "sysid": 2,
                "reference_sysid": 1,
                "offset_ned_m": [2.1, 2.1, 0],
                "initial": {"pos_ned_m": [2.1, 2.1, 0], "v_m_s": 1.0, "chi_deg": 45},
            },
            {
                "sysid": 3,
                "reference_sysid": 2,
                "offset_ned_m": [2.1, 2.1, 0],
                "initial": {"pos_ned_m": [4.2, 4.2, 0], "v_m_s": 1.0, "chi_deg": 45},
            },
            {
                "sysid": 4,
                "reference_sysid": 1,
                "offset_ned_m": [5.0, 3.0, 0],
                "initial": {"pos_ned_m": [5.0, 3.0, 0], "v_m_s": 1.0, "chi_deg": 45},
            },
        ],
    )
    scenario = load_scenario(write_scenario(tmp_path, data))
    formation = InMemoryFormation.from_scenario(scenario)
    seen_by_2: set[int] = set()
    for _ in range(600):
        formation.step()
        core = formation.companions[1]
        assert core.reference_in_use == 1
        assert core._auto is not None  # auto is on
        seen_by_2 |= set(core._auto.tracks.tracks)
    core = formation.companions[1]
    assert core._auto is not None
    assert core._auto.wanted(1)
    assert not core._auto.wanted(3) and not core._auto.wanted(4)
    counters = core.counters_dict()
    assert counters["reference_switches"] == 0
    assert counters["camera_other_neighbours"] > 0  # 3 and 4 were in view, not used
    assert seen_by_2 <= {1}


def wedge(tmp: Path, **changes: Any) -> tuple[Any, dict[int, Any], InMemoryFormation]:
    """``wedge-turn`` with changes, flown in memory: scenario, error series, formation."""
    scenario = load_scenario(write_scenario(tmp, scenario_dict("wedge-turn", **changes)))
    formation = InMemoryFormation.from_scenario(scenario)
    formation.run()
    rows = formation.plant.truth_rows
    return scenario, position_errors(scenario, truth_from_rows(rows)), formation


def test_a_reference_at_the_edge_of_the_view_is_replaced_and_the_wedge_holds(
    tmp_path: Path,
) -> None:
    """UAV 5's slot moved to 59 deg off its reference's nose, the edge of its +-60 deg
    camera: in the turns 3 leaves its view, UAV 5 follows the leader on the recomposed,
    turned offset, and returns -- and still holds its slot 90 % of the time."""
    vehicles = scenario_dict("wedge-turn")["vehicles"]
    vehicles[4]["offset_ned_m"] = [-1.6, 2.4, 0.0]
    _, errors, formation = wedge(tmp_path, vehicles=vehicles)
    e = errors[5]
    assert np.mean(e.error_m[e.t_s >= 10.0] < 1.0) >= 0.9
    log = formation.companions[4].counters_dict()["reference_switch_log"]
    assert isinstance(log, list) and len(log) >= 2
    assert {s["to"] for s in log} >= {1, 3}


def test_a_reference_seen_again_after_a_blackout_turns_the_offset_by_its_new_course(
    tmp_path: Path,
) -> None:
    """Fixed references, UAV 2's camera dark for 3 s in a turn: its track restarts when
    the leader is seen again, and so does the course that turns its offset (a course
    held from before the blackout sent it 7.7 m away)."""
    events = [{"t_s": 7.0, "uav": 2, "kind": "camera_blackout", "duration_s": 3.0}]
    defaults = {**scenario_dict("wedge-turn")["vehicle_defaults"], "reference_selection": "fixed"}
    _, errors, _ = wedge(tmp_path, duration_s=20.0, events=events, vehicle_defaults=defaults)
    e = errors[2]
    assert e.error_m[-1] < 0.2
    assert np.all(e.error_m[e.t_s >= 15.0] < 0.5)


def test_a_switch_starts_from_the_new_references_warm_track(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``case3-forward-auto`` in memory: at each switch the estimator the companion
    flies with from then on is the new reference's own track, already measured (not a
    filter started at the switch), and it is the one the companion keeps using."""
    from companion.core import CompanionCore

    switches: list[tuple[int, int, int, float]] = []
    select = CompanionCore._select_reference

    def recording(core: CompanionCore, auto: Any, time_s: float) -> None:
        before = core.reference_in_use
        select(core, auto, time_s)
        if core.reference_in_use != before:
            estimator = core.estimator
            assert estimator is auto.estimator()  # the track of the reference now in use
            assert estimator.time_s is not None
            switches.append((core.config.sysid, estimator.counters.accepted, auto.current, time_s))

    monkeypatch.setattr(CompanionCore, "_select_reference", recording)
    formation = InMemoryFormation.from_scenario(load_scenario(CONFIGS / "case3-forward-auto.yaml"))
    formation.run()
    assert switches, "the scenario switches (README: UAVs 4 and 8, twice each)"
    for sysid, accepted, to, t_s in switches:
        # A warm track: measured for a while before the switch (10 detections = 0.1 s).
        assert accepted >= 10, (sysid, to, t_s, accepted)
