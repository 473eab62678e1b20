"""The camera bridge's core without sockets: its frames against the plant's own camera."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from companion.core import CompanionCore
from formation.camera_bridge import CameraBridge, ToCompanion, ToVehicle
from formation.scenario import Scenario, companion_config, load_scenario, plant_config
from mavlink_dialect.codec import MavCodec, MavMessage
from mavlink_dialect.config_base import Address
from mavlink_dialect.ports import CAMERA_COMPONENT_ID
from sitl_plant.core import Channel, PlantCore
from tests.support.scenarios import scenario_dict

GCS = "udp:127.0.0.1:14550"
ALL_STREAMS_AT_100_HZ = {"gcs": {"global_position_int": 100.0, "attitude": 100.0}}


def scenario(tmp_path: Path, **changes: Any) -> Scenario:
    import yaml

    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(scenario_dict("case1", **changes), sort_keys=False))
    return load_scenario(path)


def bearings(data: bytes) -> list[MavMessage]:
    decoded = MavCodec(0, 0).decode(data)
    assert not decoded.errors
    return list(decoded.messages)


class Formation:
    """Plant core and companion cores in lockstep (the plant's own camera flies them),
    the plant's ground-station datagrams fed to a bridge."""

    def __init__(self, s: Scenario, bridge: CameraBridge, answer_bridge: bool = False) -> None:
        self.plant = PlantCore(plant_config(s, gcs=Address(host="127.0.0.1", port=14550)))
        self.companions = {
            i: CompanionCore(companion_config(s, v.sysid, lockstep=True))
            for i, v in enumerate(s.vehicles)
        }
        self.bridge = bridge
        self.answer_bridge = answer_bridge
        self.plant_frames: dict[int, list[MavMessage]] = {}
        self.bridge_frames: dict[int, list[MavMessage]] = {}
        self.to_plant: list[ToVehicle] = []
        self.now_s = 0.0
        for i, c in self.companions.items():
            c.handle_timer(0.0)
            for data in c.take_outgoing():
                self.plant.receive_link(i, data)
        self.plant.start()
        self._exchange()

    def _exchange(self) -> None:
        for d in self.plant.take_outgoing():
            if d.channel is Channel.GCS:
                self.bridge.receive(GCS, d.data, self.now_s)
                continue
            companion = self.companions[d.index]
            if d.channel is Channel.CAMERA:
                for msg in bearings(d.data):
                    self.plant_frames.setdefault(msg.time_usec, []).append(msg)
                companion.receive_camera(d.data, 0.0)
            else:
                companion.receive_link(d.data, 0.0)
                for data in companion.take_outgoing():
                    self.plant.receive_link(d.index, data)
        self.bridge.handle_timer(self.now_s)
        for out in self.bridge.take_outgoing():
            if isinstance(out, ToCompanion):
                for msg in bearings(out.data):
                    self.bridge_frames.setdefault(msg.time_usec, []).append(msg)
            elif self.answer_bridge:
                self.plant.receive_gcs(out.data)

    def run(self, steps: int) -> None:
        for _ in range(steps):
            self.plant.step()
            self.now_s += 0.01
            self._exchange()


def by_pair(frame: list[MavMessage]) -> dict[tuple[int, int], MavMessage]:
    return {(m.observer_sysid, m.detected_sysid): m for m in frame}


def assert_frames_match(
    plant: dict[int, list[MavMessage]],
    bridge: dict[int, list[MavMessage]],
    range_tol_m: float,
    position_tol_m: float,
) -> None:
    """Equal but for GLOBAL_POSITION_INT's resolution: ``range_tol_m`` on range, the
    angle ``position_tol_m`` subtends at the range (azimuth: the horizontal range)."""
    assert bridge.keys() == plant.keys()
    for stamp, frame in plant.items():
        ours, theirs = by_pair(bridge[stamp]), by_pair(frame)
        assert ours.keys() == theirs.keys(), stamp
        for pair, m in theirs.items():
            b = ours[pair]
            assert b.frame_id == m.frame_id
            assert b.get_srcSystem() == m.get_srcSystem() == pair[0]
            assert b.get_srcComponent() == CAMERA_COMPONENT_ID
            assert (b.range_std_m, b.angle_std_rad, b.flags) == (
                m.range_std_m,
                m.angle_std_rad,
                m.flags,
            )
            assert abs(b.range_m - m.range_m) < range_tol_m, (stamp, pair)
            horizontal_m = m.range_m * math.cos(m.elevation_rad)
            azimuth_tol_rad = position_tol_m / horizontal_m
            assert abs(b.azimuth_rad - m.azimuth_rad) < azimuth_tol_rad, (stamp, pair)
            assert abs(b.elevation_rad - m.elevation_rad) < position_tol_m / m.range_m, (
                stamp,
                pair,
            )


def test_frames_are_the_plant_cameras_for_the_same_states_and_seed(tmp_path: Path) -> None:
    # A narrow field of view and dropouts: which pairs a frame has, and how many random
    # draws it takes, change from frame to frame.
    s = scenario(
        tmp_path,
        telemetry=ALL_STREAMS_AT_100_HZ,
        camera={"fov_azimuth_half_deg": 70.0, "dropout_probability": 0.2},
    )
    bridge = CameraBridge(s, {v.sysid: GCS for v in s.vehicles})
    formation = Formation(s, bridge)
    formation.run(300)
    assert 250 < len(formation.plant_frames) <= 301  # a frame with no detection sends nothing
    # GLOBAL_POSITION_INT resolves ~1 cm; the noise (0.05 m on range) of another draw
    # would be far outside.
    assert_frames_match(formation.plant_frames, formation.bridge_frames, 0.02, 0.016)
    stats = bridge.stats()
    assert stats["frames"] == 301
    detections = stats["detections"]
    assert isinstance(detections, dict)
    assert detections["dropped"] > 0 and detections["outside_fov"] > 0
    assert counts_of(formation.plant.counters_dict()) == {
        k: detections[k] for k in ("detected", "outside_fov", "outside_range", "dropped")
    }


def counts_of(counters: dict[str, Any]) -> dict[str, int]:
    plant = counters["plant"]
    names = {"detected": "detections", "outside_fov": "outside_fov"}
    names |= {"outside_range": "outside_range", "dropped": "dropped"}
    return {k: plant.get(f"camera_{name}", 0) for k, name in names.items()}


def test_another_seed_gives_other_noise(tmp_path: Path) -> None:
    s = scenario(tmp_path, telemetry=ALL_STREAMS_AT_100_HZ)
    formation = Formation(s, CameraBridge(s, {v.sysid: GCS for v in s.vehicles}, seed=7))
    formation.run(20)
    with pytest.raises(AssertionError):
        assert_frames_match(formation.plant_frames, formation.bridge_frames, 0.02, 0.016)
