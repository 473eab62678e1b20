"""Issue 9 in memory: scenario keys, the lockstep barrier under impairment, events, metrics."""

from __future__ import annotations

import dataclasses
import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from companion.differentiator import DifferentiatorParams, SecondOrderDifferentiator
from companion.engagement import Engagement
from formation.config_loading import ConfigError
from formation.fault_metrics import recovery_s, time_in_failsafe_s, time_in_state_s
from formation.inmemory import InMemoryFormation
from formation.metrics import ErrorSeries
from formation.run_records import StatusSeries
from formation.scenario import Scenario, load_scenario, plant_config
from formation.supervision import Supervisor
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.modes import MainMode, base_mode, custom_mode
from sitl_plant.core import Channel
from sitl_plant.runner import PlantRunner
from tests.support.scenarios import CONFIGS, scenario_dict

IMPAIRED = {"loss": 0.2, "delay_s": 0.03, "jitter_s": 0.02, "duplicate": 0.05, "corrupt": 0.05}


def validated(data: dict[str, Any]) -> Scenario:
    """As read from a file (YAML lists become tuples there)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scenario.yaml"
        path.write_text(yaml.safe_dump(data))
        return load_scenario(path)


def scenario(**changes: Any) -> Scenario:
    return validated(scenario_dict("case1", **changes))


def test_vehicle_links_override_the_scenarios_key_by_key() -> None:
    data = scenario_dict("case1", links={"camera": {"loss": 0.2, "delay_s": 0.03}})
    data["vehicles"][2]["links"] = {"camera": {"loss": 0.5}, "uplink": {"duplicate": 0.1}}
    s = validated(data)
    assert (s.vehicles[0].links.camera.loss, s.vehicles[0].links.camera.delay_s) == (0.2, 0.03)
    assert (s.vehicles[2].links.camera.loss, s.vehicles[2].links.camera.delay_s) == (0.5, 0.03)
    assert s.vehicles[2].links.uplink.duplicate == 0.1
    assert s.vehicles[1].links.uplink.ideal


@pytest.mark.parametrize(
    ("events", "message"),
    [
        ([{"t_s": 1, "uav": 9, "kind": "camera_blackout", "duration_s": 1}], "UAV 9"),
        ([{"t_s": 1, "uav": 2, "kind": "companion_restart"}], "kill it first"),
        (
            [{"t_s": 1, "uav": 2, "kind": "companion_kill"}] * 2,
            "no running companion",
        ),
        ([{"t_s": 1, "uav": 2, "kind": "link_outage", "duration_s": 1, "links": []}], "links"),
        ([{"t_s": 1, "uav": 2, "kind": "meteor"}], "events[0]: 'meteor' is not one of"),
        (
            [{"t_s": 1, "uav": 2, "kind": "camera_blackout"}],
            "events[0].duration_s: missing",  # the union's tag is no key the user wrote
        ),
    ],
)
def test_impossible_events_are_refused_with_their_key(
    events: list[dict[str, Any]], message: str
) -> None:
    with pytest.raises(ConfigError, match="events") as caught:
        scenario(events=events)
    assert message in str(caught.value)


def test_a_bad_scenario_wide_link_is_reported_at_its_own_key() -> None:
    with pytest.raises(ConfigError) as caught:
        scenario(links={"camera": {"loss": 1.5}})
    assert ": links.camera.loss: " in str(caught.value)
    assert "more problem" not in str(caught.value)


def test_an_event_past_the_end_is_valid_and_does_not_happen() -> None:
    s = scenario(duration_s=1.0, events=[{"t_s": 5.0, "uav": 3, "kind": "companion_kill"}])
    formation = InMemoryFormation.from_scenario(s)
    formation.run()
    assert formation.plant.dead == set() and 2 in formation.companions


@pytest.mark.parametrize(
    ("downlink", "fewest"),
    [
        (IMPAIRED, 150),  # ~80 % of 300 telemetry steps answered
        # stamps up to 1.2 s late: most come out of order (dropped); some look like an
        # autopilot restart, which the companion takes only when three in a row say so
        ({"delay_s": 0.6, "jitter_s": 0.6}, 20),
    ],
    ids=["impaired", "seconds-late"],
)
def test_the_lockstep_barrier_owes_exactly_what_companions_answer_over_impaired_links(
    downlink: dict[str, Any], fewest: int
) -> None:
    """Before each step, every answer the plant waits for has come: a prediction that
    expected one more would stall a networked run at every such step."""
    links = {"camera": IMPAIRED, "uplink": IMPAIRED, "downlink": downlink}
    formation = InMemoryFormation.from_scenario(scenario(links=links, duration_s=3.0))
    plant = formation.plant
    owed = sum(len(o) for o in plant.owed)
    for _ in range(plant.config.steps):
        for datagram in plant.take_outgoing():
            companion = formation.companions[datagram.index]
            if datagram.channel is Channel.CAMERA:
                companion.receive_camera(datagram.data, 0.0)
            elif datagram.channel is Channel.LINK:
                companion.receive_link(datagram.data, 0.0)
                for data in companion.take_outgoing():
                    plant.receive_link(datagram.index, data)
        assert plant.lockstep_pending() == [], plant.step_index
        plant.step()
        owed += sum(len(o) for o in plant.owed)
    # ... and nothing it did not wait for (that answer would race the next step)
    sent = [c.setpoints_sent for c in formation.companions.values()]
    assert sum(sent) == owed - sum(len(o) for o in plant.owed)
    assert all(fewest < n < 300 for n in sent), sent


def test_keepalive_gives_the_last_telemetry_again_and_asks_for_no_answer() -> None:
    formation = InMemoryFormation.from_scenario(scenario(duration_s=1.0))
    for _ in range(10):
        formation.step()
    plant = formation.plant
    for datagram in plant.take_outgoing():  # this step's datagrams, answered
        companion = formation.companions[datagram.index]
        if datagram.channel is Channel.LINK:
            companion.receive_link(datagram.data, 0.0)
            for data in companion.take_outgoing():
                plant.receive_link(datagram.index, data)
    assert plant.lockstep_pending() == []
    plant.keepalive()  # the plant waits on, for whatever reason
    again = plant.take_outgoing()
    assert sorted(d.index for d in again) == [0, 1, 2, 3]
    for datagram in again:
        companion = formation.companions[datagram.index]
        companion.receive_link(datagram.data, 5.0)
        assert companion.take_outgoing() == []  # no setpoint: the stamp was answered
        assert not companion._telemetry_stale(5.5)  # it heard its autopilot at 5.0
    assert plant.counters["lockstep_keepalives"] == 4


def test_a_killed_companion_is_not_waited_for_and_its_traffic_is_dropped() -> None:
    s = scenario(
        duration_s=2.0,
        events=[
            {"t_s": 0.5, "uav": 3, "kind": "companion_kill"},
            {"t_s": 1.0, "uav": 3, "kind": "companion_restart"},
        ],
    )
    formation = InMemoryFormation.from_scenario(s)
    plant = formation.plant
    kept = formation.companions[2]
    for _ in range(60):
        formation.step()
    assert 2 not in formation.companions and 2 in plant.dead
    assert plant.lockstep_pending() == [0, 1, 3]  # owed this step; the dead one is not waited for
    plant.receive_link(2, b"".join(kept.take_outgoing()) or b"\xfd")  # the dead one speaks
    assert plant.counters["uplink_from_dead_companion"] == 1
    for _ in range(60):
        formation.step()
    assert 2 in formation.companions and formation.companions[2] is not kept
    assert plant.dead == set() and plant.counters["companions_rejoined"] == 1


def test_a_vehicles_links_that_are_no_mapping_are_refused_at_their_key() -> None:
    data = scenario_dict("case1", links={"camera": {"loss": 0.2}})
    data["vehicles"][1]["links"] = [1, 2]
    with pytest.raises(ConfigError, match=r"vehicles\[1\]\.links: "):
        validated(data)


@pytest.mark.parametrize("name", sorted(p.stem for p in CONFIGS.glob("*.yaml")))
def test_every_scenario_in_configs_is_valid(name: str) -> None:
    s = load_scenario(CONFIGS / f"{name}.yaml")
    assert s.name == name


def test_a_death_after_a_scripted_kill_and_restart_is_not_taken_as_expected() -> None:
    class FakeChild:
        def __init__(self, name: str) -> None:
            self.name, self.code, self.lines = name, None, []

        def poll(self) -> int | None:
            return self.code

        def kill(self) -> None:
            self.code = -9

        def send(self, line: str) -> None:
            self.lines.append(line)

    plant = FakeChild("plant")
    s = scenario(supervision={"restart": "on_failure", "max_restarts": 1})
    supervisor = Supervisor(s, lambda sysid, _: FakeChild(f"companion-{sysid}"), plant)  # type: ignore[arg-type, return-value]
    supervisor.on_event("companion_kill", 3, 15.0)
    supervisor.on_event("companion_restart", 3, 18.0)  # before check() saw the kill
    supervisor.check()
    assert supervisor.deaths == [] and plant.lines == []
    supervisor.live[3].code = 1  # the new one dies on its own
    supervisor.check()
    assert [d.sysid for d in supervisor.deaths] == [3]
    assert plant.lines == ["died 3 1.0"]
    supervisor.on_event("companion_restart", 3, 19.0)
    supervisor.live[3].code = 1  # and again: no more restarts than max_restarts
    supervisor.check()
    assert plant.lines == ["died 3 1.0", "died 3"]
    assert "companion-3 died (exit status 1)" in supervisor.failure()


def test_a_control_line_with_an_absurd_delay_is_refused_not_fatal(
    capsys: pytest.CaptureFixture[str],
) -> None:
    runner = PlantRunner(plant_config(scenario()), Path("unused"), lockstep=True)
    runner._control(["died", "2", "1e308"])
    runner._control(["died", "9"])
    runner._control(["explode"])
    assert runner.core.dead == set()
    assert capsys.readouterr().err.count("ignored") == 3
    runner._control(["died", "2", "0.5"])
    assert runner.core.dead == {1}


def test_a_blind_camera_detects_nothing_and_the_others_see_as_before() -> None:
    blind = {"t_s": 0.2, "uav": 2, "kind": "camera_blackout", "duration_s": 0.3}
    runs = {}
    for name, events in (("clear", []), ("blind", [blind])):
        formation = InMemoryFormation.from_scenario(scenario(duration_s=1.0, events=events))
        frames: dict[int, list[int]] = {}
        for _ in range(100):
            for d in formation.plant.outgoing:
                if d.channel is Channel.CAMERA:
                    frames.setdefault(d.index, []).append(formation.plant.step_index)
            formation.step()
        runs[name] = frames
    blind_steps = set(range(1, 100)) - set(runs["blind"][1])
    assert blind_steps == set(range(20, 50))
    assert runs["blind"][3] == runs["clear"][3]


def _heartbeat(mode: MainMode, status: int) -> Any:
    return mavlink.MAVLink_heartbeat_message(
        1, 12, base_mode(True, mode), custom_mode(mode), status, 3
    )


@pytest.mark.parametrize(
    ("status", "reengage", "asks"),
    [
        (mavlink.MAV_STATE_CRITICAL, True, True),  # the autopilot's failsafe
        (mavlink.MAV_STATE_ACTIVE, True, False),  # a pilot's mode change: the pilot wins
        (mavlink.MAV_STATE_CRITICAL, False, False),  # not asked to
    ],
)
def test_engagement_is_taken_back_only_after_a_failsafe(
    status: int, reengage: bool, asks: bool
) -> None:
    e = Engagement(2, True, 1.0, reengage)
    e.on_heartbeat(_heartbeat(MainMode.OFFBOARD, mavlink.MAV_STATE_ACTIVE))
    assert e.engaged and e.due(0.0) == []
    e.on_heartbeat(_heartbeat(MainMode.POSCTL, status))
    due = e.due(5.0)
    assert bool(due) is asks
    if asks:
        assert due[0].command == mavlink.MAV_CMD_DO_SET_MODE
        assert due[0].param2 == float(MainMode.OFFBOARD)
        assert e.reengagements == 1


def test_the_differentiator_catches_up_on_missed_periods_exactly() -> None:
    params = DifferentiatorParams(r_per_s=20.0, dt_s=0.01)
    one, many = SecondOrderDifferentiator(params), SecondOrderDifferentiator(params)
    for n in (0.0, 0.3, 0.7):
        for _ in range(3):
            one.step(n)
        many.step(n, 3)
        assert (many.x1, many.x2) == pytest.approx((one.x1, one.x2), rel=1e-12, abs=1e-15)
    with pytest.raises(ValueError):
        many.step(1.0, 0)


def _errors(t: list[float], e: list[float]) -> ErrorSeries:
    ta = np.array(t, dtype=np.float64)
    return ErrorSeries(1, ta, np.zeros((len(t), 3)), np.array(e, dtype=np.float64))


def test_recovery_is_the_time_back_below_the_threshold_for_good() -> None:
    t = [i * 0.5 for i in range(13)]  # 0 .. 6 s
    e = [0.1, 0.1, 3.0, 2.0, 0.5, 2.0, 0.5, 0.5, 0.5, 0.5, 1.0, 0.2, 0.2]
    # 2.0 s: below for 0.5 s only; 3.0 s: below for 2 s (held); 1.0 is not below 1.0
    assert recovery_s(_errors(t, e), 1.0, 1.0) == pytest.approx(2.0)
    assert recovery_s(_errors(t, e), 0.0, 1.0) == 0.0
    assert recovery_s(_errors(t, [5.0] * 13), 1.0, 1.0) is None
    assert recovery_s(_errors(t, e), 5.5, 1.0) == 0.0  # below to the end of the run


def test_time_in_failsafe_and_in_companion_states() -> None:
    assert time_in_failsafe_s([[1.0, 2.5], [4.0, None]], 10.0) == pytest.approx(7.5)
    coasting, lost = mavlink.FORMATION_STATE_COASTING, mavlink.FORMATION_STATE_LOST
    states = [coasting, coasting, lost, lost, 0]
    t = [0.0, 0.01, 0.02, 5.0, 5.01]  # the gap after 0.02 s stands for 0.1 s at most
    n = len(t)
    status = StatusSeries(
        1,
        np.array(t),
        np.array(states),
        *(np.zeros((n, 3)),) * 2,
        *(np.zeros(n),) * 3,
        np.zeros((n, 3)),
        np.zeros(n, dtype=np.int64),
        np.zeros(n),
        np.zeros(n, dtype=np.int64),
    )
    assert time_in_state_s(status, coasting) == pytest.approx(0.02)
    assert time_in_state_s(status, lost) == pytest.approx(0.11)
    assert math.isclose(time_in_state_s(None, lost), 0.0)
    # Real time: a step time that steps back (fresh telemetry corrects the companion's
    # extrapolated clock) stands for nothing, never for a negative time.
    back = dataclasses.replace(status, t_s=np.array([0.0, 0.01, 0.005, 0.015, 0.025]))
    assert time_in_state_s(back, coasting) == pytest.approx(0.01)
    assert time_in_state_s(back, lost) == pytest.approx(0.02)
