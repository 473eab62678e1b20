"""The camera bridge's core without sockets: its frames against the plant's own camera; and
what its command line refuses."""

from __future__ import annotations

import math
import select
import socket
from pathlib import Path
from typing import Any

import pytest

from companion.core import CompanionCore
from formation.camera_bridge import REQUEST_RETRY_S, CameraBridge, ToCompanion, ToVehicle
from formation.scenario import Scenario, companion_config, load_scenario, plant_config
from mavlink_dialect.codec import MavCodec, MavMessage
from mavlink_dialect.config_base import Address
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.geodesy import ned_to_geodetic
from mavlink_dialect.ports import AUTOPILOT_COMPONENT_ID, CAMERA_COMPONENT_ID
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
            turn = math.remainder(b.azimuth_rad - m.azimuth_rad, math.tau)  # -pi is pi
            assert abs(turn) < azimuth_tol_rad, (stamp, pair)
            assert abs(b.elevation_rad - m.elevation_rad) < position_tol_m / m.range_m, (
                stamp,
                pair,
            )


@pytest.mark.parametrize("autopilot", ["generic", "ardupilot"])
def test_frames_are_the_plant_cameras_for_the_same_states_and_seed(
    tmp_path: Path, autopilot: str
) -> None:
    # An emulated ArduPlane banks: its ATTITUDE has a roll, its yaw and pitch stay the
    # velocity frame's, which is the camera's.
    # Dropouts and a blackout: which pairs a frame has, and how many random draws it
    # takes, change from frame to frame. (A narrow field of view or the minimum range would
    # too, but a pair on their edge may fall either side by GLOBAL_POSITION_INT's
    # centimetre, and one frame's other draw count parts the two random streams for good:
    # UAVs 1 and 3 pass within 0.5 m.)
    s = scenario(
        tmp_path,
        telemetry=ALL_STREAMS_AT_100_HZ,
        camera={"dropout_probability": 0.2, "range_min_m": 0.0},
        events=[{"kind": "camera_blackout", "uav": 4, "t_s": 1.0, "duration_s": 1.0}],
        vehicle_defaults={"autopilot": autopilot},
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
    assert detections["dropped"] > 0
    assert detections["blackout"] > 0
    assert counts_of(formation.plant.counters_dict()) == {
        k: detections[k]
        for k in ("detected", "outside_fov", "outside_range", "occluded", "dropped", "blackout")
    }


def counts_of(counters: dict[str, Any]) -> dict[str, int]:
    plant = counters["plant"]
    names = {"detected": "detections", "outside_fov": "outside_fov"}
    names |= {"outside_range": "outside_range", "occluded": "occluded", "dropped": "dropped"}
    names |= {"blackout": "blackout_detections"}
    return {k: plant.get(f"camera_{name}", 0) for k, name in names.items()}


def test_another_seed_gives_other_noise(tmp_path: Path) -> None:
    s = scenario(tmp_path, telemetry=ALL_STREAMS_AT_100_HZ)
    formation = Formation(s, CameraBridge(s, {v.sysid: GCS for v in s.vehicles}, seed=7))
    formation.run(20)
    with pytest.raises(AssertionError):
        assert_frames_match(formation.plant_frames, formation.bridge_frames, 0.02, 0.016)


# -- synthetic telemetry ----------------------------------------------------------------

LINK_A, LINK_B = "udp:127.0.0.1:1", "tcp:127.0.0.1:2"


def report(
    sysid: int,
    time_s: float,
    pos_ned_m: tuple[float, float, float],
    vel_ned_m_s: tuple[float, float, float] = (1.0, 0.0, 0.0),
    yaw_rad: float = 0.0,
    component: int = AUTOPILOT_COMPONENT_ID,
    home: tuple[float, float, float] = (47.397742, 8.545594, 488.0),
) -> bytes:
    """GLOBAL_POSITION_INT and ATTITUDE of one vehicle at one boot time, as it sends them."""
    codec = MavCodec(sysid, component)
    lat, lon, alt = ned_to_geodetic(pos_ned_m, *home)
    ms = round(time_s * 1000)
    gpi = mavlink.MAVLink_global_position_int_message(
        ms,
        round(lat * 1e7),
        round(lon * 1e7),
        round(alt * 1000),
        round(-pos_ned_m[2] * 1000),
        *(round(v * 100) for v in vel_ned_m_s),
        0,
    )
    att = mavlink.MAVLink_attitude_message(ms, 0.0, 0.0, yaw_rad, 0.0, 0.0, 0.0)
    return codec.encode(gpi) + codec.encode(att)


def ack(sysid: int, result: int, target_component: int = CAMERA_COMPONENT_ID) -> bytes:
    msg = mavlink.MAVLink_command_ack_message(
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, result, 0, 0, sysid, target_component
    )
    return MavCodec(sysid, AUTOPILOT_COMPONENT_ID).encode(msg)


def quiet_scenario(tmp_path: Path, **camera: Any) -> Scenario:
    """Case 1's four UAVs with a noiseless camera."""
    settings = {"range_sigma_m": 0.0, "angle_sigma_rad": 0.0, **camera}
    return scenario(tmp_path, camera=settings)


def packets(bridge: CameraBridge) -> list[MavMessage]:
    return [
        m
        for out in bridge.take_outgoing()
        if isinstance(out, ToCompanion)
        for m in bearings(out.data)
    ]


def fly_line(bridge: CameraBridge, links: dict[int, str], t_s: float, now_s: float) -> None:
    """Each UAV i at (2 i + t, 0, 0), 1 m/s north, reported at boot time ``t_s``."""
    for sysid, link in links.items():
        bridge.receive(link, report(sysid, t_s, (2.0 * sysid + t_s, 0.0, 0.0)), now_s)


def test_a_frame_waits_for_every_vehicle_to_report_its_delivery_time(tmp_path: Path) -> None:
    s = quiet_scenario(tmp_path)
    links = {1: LINK_A, 2: LINK_A, 3: LINK_B, 4: LINK_B}
    bridge = CameraBridge(s, links)
    fly_line(bridge, links, 0.0, 0.0)
    first = packets(bridge)
    assert {m.time_usec for m in first} == {0} and len(first) == 12
    for sysid in (1, 2, 3):
        bridge.receive(links[sysid], report(sysid, 0.01, (2.0 * sysid + 0.01, 0, 0)), 0.001)
        assert packets(bridge) == []
    bridge.receive(LINK_B, report(4, 0.01, (8.01, 0.0, 0.0)), 0.001)
    frame = packets(bridge)
    assert {m.time_usec for m in frame} == {6000}  # delivered at 0.01 s, 0.004 s latency
    assert {m.frame_id for m in frame} == {1}
    seen = {(m.observer_sysid, m.detected_sysid): m for m in frame}
    assert seen[(1, 2)].range_m == pytest.approx(2.0, abs=0.011)
    assert seen[(2, 1)].azimuth_rad == pytest.approx(math.pi, abs=0.01)
    assert {m.get_srcSystem() for m in frame} == {1, 2, 3, 4}


@pytest.mark.parametrize(("rate_hz", "steps"), [(25.0, [0, 4, 8, 12]), (30.0, [0, 4, 7, 10])])
def test_frames_come_at_the_plants_frame_steps(
    tmp_path: Path, rate_hz: float, steps: list[int]
) -> None:
    s = quiet_scenario(tmp_path, rate_hz=rate_hz, latency_s=0.0)
    links = dict.fromkeys((1, 2, 3, 4), LINK_A)
    bridge = CameraBridge(s, links)
    stamps = []
    for k in range(13):
        fly_line(bridge, links, k * 0.01, k * 0.001)
        stamps += sorted({m.time_usec for m in packets(bridge)})
    assert stamps == [k * 10000 for k in steps]


def test_vehicles_on_one_link_are_told_apart_by_system_id(tmp_path: Path) -> None:
    s = quiet_scenario(tmp_path)
    bridge = CameraBridge(s, {1: LINK_A, 2: LINK_A, 3: LINK_B, 4: LINK_B})
    one_datagram = b"".join(report(i, 0.0, (2.0 * i, 0.0, 0.0)) for i in (1, 2))
    bridge.receive(LINK_A, one_datagram, 0.0)
    bridge.receive(LINK_A, report(3, 0.0, (6.0, 0.0, 0.0)), 0.0)  # 3 is on LINK_B
    bridge.receive(LINK_B, report(3, 0.0, (6.0, 0.0, 0.0)), 0.0)
    bridge.receive(LINK_B, report(4, 0.0, (8.0, 0.0, 0.0)), 0.0)
    stats = bridge.stats()
    assert stats["telemetry_refused"] == {"wrong_link": 2}
    frame = packets(bridge)
    pairs = {(m.observer_sysid, m.detected_sysid): m.range_m for m in frame}
    assert pairs[(1, 3)] == pytest.approx(4.0, abs=0.011)
    assert pairs[(4, 2)] == pytest.approx(4.0, abs=0.011)


def test_refused_telemetry_is_counted_by_reason_and_dropped(tmp_path: Path) -> None:
    s = quiet_scenario(tmp_path)
    bridge = CameraBridge(s, {1: LINK_A, 2: LINK_A})
    bridge.receive(LINK_A, report(9, 0.0, (0.0, 0.0, 0.0)), 0.0)
    bridge.receive(LINK_A, report(1, 0.0, (0.0, 0.0, 0.0), component=191), 0.0)
    codec = MavCodec(1, AUTOPILOT_COMPONENT_ID)
    no_fix = mavlink.MAVLink_global_position_int_message(0, 0, 0, 0, 0, 0, 0, 0, 0)
    nan = mavlink.MAVLink_attitude_message(0, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0)
    tilted = mavlink.MAVLink_attitude_message(0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0)
    bridge.receive(LINK_A, codec.encode(no_fix) + codec.encode(nan) + codec.encode(tilted), 0.0)
    bridge.receive(LINK_A, report(1, 0.5, (0.0, 0.0, 0.0)), 0.0)
    bridge.receive(LINK_A, report(1, 0.5, (0.0, 0.0, 0.0)), 0.0)
    bridge.receive(LINK_A, report(1, 0.2, (0.0, 0.0, 0.0)), 0.0)
    bridge.receive(LINK_A, b"\xfd\x09garbage", 0.0)
    stats = bridge.stats()
    assert stats["telemetry_refused"] == {
        "unknown_sysid": 2,
        "not_autopilot": 2,
        "no_fix": 1,
        "not_finite": 1,
        "out_of_range": 1,
        "duplicate": 2,
        "out_of_order": 2,
    }
    vehicles = stats["vehicles"]
    assert vehicles["1"]["last_position_time_boot_ms"] == 500
    counters = stats["counters"]
    assert sum(n for k, n in counters.items() if k.startswith("decode_error_"))
    # A boot clock far back is a reboot: the history starts again.
    bridge.receive(LINK_A, report(1, 3.0, (0.0, 0.0, 0.0)), 5.0)
    bridge.receive(LINK_A, report(1, 0.1, (0.0, 0.0, 0.0)), 5.0)
    assert bridge.stats()["counters"]["vehicle_clock_resets"] == 1


def sent_commands(bridge: CameraBridge) -> list[MavMessage]:
    out = []
    for item in bridge.take_outgoing():
        assert isinstance(item, ToVehicle)
        out += [m for m in bearings(item.data) if m.get_type() == "COMMAND_LONG"]
    return out


def test_streams_are_asked_for_at_the_camera_rate_until_acknowledged(tmp_path: Path) -> None:
    s = quiet_scenario(tmp_path, rate_hz=50.0)
    bridge = CameraBridge(s, {1: LINK_A})
    bridge.handle_timer(0.0)
    assert sent_commands(bridge) == []  # nothing before the vehicle speaks on a udp link
    bridge.receive(LINK_A, report(1, 0.0, (0.0, 0.0, 0.0)), 0.1)
    bridge.handle_timer(0.1)
    (first,) = sent_commands(bridge)
    assert (first.command, first.param1, first.param2) == (
        mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        20000.0,
    )
    assert (first.target_system, first.target_component) == (1, AUTOPILOT_COMPONENT_ID)
    assert first.get_srcComponent() == CAMERA_COMPONENT_ID
    bridge.handle_timer(0.2)
    assert sent_commands(bridge) == []
    bridge.handle_timer(0.1 + REQUEST_RETRY_S)
    assert [m.param1 for m in sent_commands(bridge)] == [first.param1]  # retried
    bridge.receive(LINK_A, ack(1, mavlink.MAV_RESULT_ACCEPTED, target_component=191), 0.7)
    bridge.handle_timer(0.7)
    assert sent_commands(bridge) == []  # the companion's ACK, not ours
    bridge.receive(LINK_A, ack(1, mavlink.MAV_RESULT_ACCEPTED), 0.8)
    bridge.handle_timer(0.8)
    assert [m.param1 for m in sent_commands(bridge)] == [mavlink.MAVLINK_MSG_ID_ATTITUDE]
    bridge.receive(LINK_A, ack(1, mavlink.MAV_RESULT_DENIED), 0.9)
    bridge.handle_timer(5.0)
    assert sent_commands(bridge) == []
    counters = bridge.stats()["counters"]
    assert counters["intervals_accepted"] == 1
    assert counters["intervals_refused_result_2"] == 1


def test_heartbeats_go_first_only_where_the_link_needs_it(tmp_path: Path) -> None:
    s = quiet_scenario(tmp_path)
    bridge = CameraBridge(
        s, {1: LINK_A, 2: "udpout:127.0.0.1:3"}, speak_first=frozenset({"udpout:127.0.0.1:3"})
    )
    bridge.handle_timer(0.0)
    out = bridge.take_outgoing()
    assert [(o.link, o.sysid) for o in out if isinstance(o, ToVehicle)] == [
        ("udpout:127.0.0.1:3", 2)
    ]
    (heartbeat,) = bearings(out[0].data)
    assert heartbeat.type == mavlink.MAV_TYPE_CAMERA
    assert heartbeat.get_srcComponent() == CAMERA_COMPONENT_ID


def test_a_silent_vehicle_is_left_out_and_the_others_go_on(tmp_path: Path) -> None:
    s = quiet_scenario(tmp_path)
    links = dict.fromkeys((1, 2, 3), LINK_A)
    bridge = CameraBridge(s, links)
    fly_line(bridge, links, 0.0, 0.0)
    assert len(packets(bridge)) == 6
    for k in range(1, 5):
        for sysid in (1, 2):
            bridge.receive(LINK_A, report(sysid, k * 0.01, (2.0 * sysid, 0, 0)), 0.5 * k)
    # UAV 3 is silent from 0 s: awaited until STALE_S, then left out.
    frames = packets(bridge)
    assert {(m.observer_sysid, m.detected_sysid) for m in frames} == {(1, 2), (2, 1)}
    detections = bridge.stats()["detections"]
    assert detections["not_reporting"] > 0


def test_occluded_neighbours_are_counted(tmp_path: Path) -> None:
    s = quiet_scenario(tmp_path, occlusion={"enabled": True})
    links = dict.fromkeys((1, 2, 3, 4), LINK_A)
    bridge = CameraBridge(s, links)
    fly_line(bridge, links, 0.0, 0.0)
    # In a line 2 m apart: each UAV sees only the next ones, which hide the others.
    pairs = {(m.observer_sysid, m.detected_sysid) for m in packets(bridge)}
    assert pairs == {(1, 2), (2, 1), (2, 3), (3, 2), (3, 4), (4, 3)}
    detections = bridge.stats()["detections"]
    assert (detections["detected"], detections["occluded"]) == (6, 6)


def test_wall_time_base_stamps_each_observer_on_its_own_clock(tmp_path: Path) -> None:
    s = quiet_scenario(tmp_path, latency_s=0.0, rate_hz=10.0)
    links = {1: LINK_A, 2: LINK_B}
    bridge = CameraBridge(s, links, time_base="wall")
    boot_s = {1: 100.0, 2: 250.0}  # each boot clock reads now - boot
    delay_s = 0.01  # the fastest report travels this long (jitter on top)
    for k in range(20):
        now = 300.0 + 0.05 * k
        for sysid in (1, 2):
            sent = now - delay_s - (0.02 if k % 3 else 0.0)
            t_vehicle = sent - boot_s[sysid]
            north = 10.0 * sysid + sent  # 1 m/s north on the common clock
            bridge.receive(links[sysid], report(sysid, t_vehicle, (north, 0.0, 0.0)), now)
        bridge.handle_timer(now)
    frames = packets(bridge)
    assert frames
    for m in frames:
        # The offset holds the fastest report's delay: the frame describes the world that
        # much before its due time on the runner's 10 Hz grid, and says so.
        due_now_s = m.time_usec / 1e6 + boot_s[m.observer_sysid] + delay_s
        assert due_now_s * 10 == pytest.approx(round(due_now_s * 10), abs=1e-3)
        assert m.range_m == pytest.approx(10.0, abs=0.02)  # both extrapolated to one instant
    offsets = {k: v["clock_offset_s"] for k, v in bridge.stats()["vehicles"].items()}
    assert offsets["1"] == pytest.approx(boot_s[1] + delay_s, abs=1e-3)
    assert offsets["2"] == pytest.approx(boot_s[2] + delay_s, abs=1e-3)


# -- the command line -------------------------------------------------------------------


@pytest.mark.parametrize(
    ("vehicles", "problem"),
    [
        (["1=udp:127.0.0.1:9"], None),
        (["1=udpin:127.0.0.1:9"], None),  # companion.link_transport's spelling too
        (["9=udp:127.0.0.1:9"], "has no UAV 9"),
        (["1=serial:/dev/ttyS0"], "expected udpout:HOST:PORT, udp:HOST:PORT or tcp:HOST:PORT"),
        (["1=tcp:127.0.0.1:70000"], "within 1..65535"),
        (["one=udp:127.0.0.1:9"], "expected SYSID=URL"),
        (["1=udp:127.0.0.1:9", "1=tcp:127.0.0.1:9"], "1 is given twice"),
    ],
)
def test_bad_command_lines_are_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], vehicles: list[str], problem: str | None
) -> None:
    from formation.cli import main

    path = tmp_path / "s.yaml"
    import yaml

    path.write_text(yaml.safe_dump(scenario_dict("case1"), sort_keys=False))
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    port = taken.getsockname()[1]
    args = ["camera", "--scenario", str(path)]
    for v in vehicles:
        args += ["--vehicle", v.replace(":9", f":{port}")]
    try:
        assert main(args) == 2
    finally:
        taken.close()
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("formation camera: "), err
    # A valid command line whose udp port is taken fails at the bind, before it runs.
    assert (problem or "Address already in use") in err


def test_the_cameras_links_are_the_companions_but_udp_answers_every_recent_peer() -> None:
    """``formation camera`` opens its links with ``companion.link_transport``: TCP is its
    reconnecting ``TcpLink``; ``udp:`` (or ``udpin:``) is bound as the companion's, but
    answers each of the latest ``MAX_UDP_PEERS`` senders, not just the last one."""
    from companion.link_transport import TcpLink, UdpOutLink
    from formation.camera_runner import MAX_UDP_PEERS, _open, parse_link_url
    from tests.support.ports import free_port_block, free_udp_block

    tcp = _open(parse_link_url(f"tcp:127.0.0.1:{free_port_block(1)}"), 0.0)
    udpout = _open(parse_link_url("udpout:127.0.0.1:9"), 0.0)
    assert isinstance(tcp, TcpLink) and isinstance(udpout, UdpOutLink)
    tcp.close()
    udpout.close()
    port = free_udp_block(1)
    link = _open(parse_link_url(f"udpin:127.0.0.1:{port}"), 0.0)
    peers = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(MAX_UDP_PEERS + 1)]
    try:
        assert link.send(b"nobody yet", 0.0) and link.counters["unsent_no_peer"] == 1
        for peer in peers:
            peer.bind(("127.0.0.1", 0))
            peer.settimeout(5)
            peer.sendto(b"hello", ("127.0.0.1", port))
            peer.sendto(b"again", ("127.0.0.1", port))  # a peer is one peer however often heard
            for wanted in (b"hello", b"again"):
                registration = link.poll_registration()
                assert registration is not None
                poller = select.poll()
                poller.register(*registration)
                assert poller.poll(5000), "the datagram never came"
                assert link.receive(0.0) == wanted
        assert link.counters["peers_heard"] == MAX_UDP_PEERS + 1
        assert link.send(b"answer", 0.0)
        for peer in peers[1:]:
            assert peer.recv(100) == b"answer"
        peers[0].setblocking(False)
        with pytest.raises(BlockingIOError):  # the oldest one was forgotten
            peers[0].recv(100)
    finally:
        link.close()
        for peer in peers:
            peer.close()


def test_wall_time_base_carries_a_turning_observer_on_to_the_image_time(tmp_path: Path) -> None:
    s = quiet_scenario(tmp_path, latency_s=0.0, rate_hz=10.0)
    bridge = CameraBridge(s, {1: LINK_A, 2: LINK_A}, time_base="wall")
    turn_rad_s, uptime_s = 1.0, 1000.0  # the vehicle's clock reads the runner's + this
    azimuths = {}
    for k in range(1, 12):
        sent = 0.1 * k - 0.05  # reports half a frame before each frame
        t = sent + uptime_s
        still = (0.0, 0.0, 0.0)
        observer = report(1, t, (0.0, 0.0, 0.0), still, yaw_rad=turn_rad_s * sent - 0.5)
        bridge.receive(LINK_A, observer + report(2, t, (10.0, 0.0, 0.0), still), sent)
        bridge.handle_timer(0.1 * k)
        for m in packets(bridge):
            if m.observer_sysid == 1:
                azimuths[round((m.time_usec / 1e6 - uptime_s) * 10)] = m.azimuth_rad
    assert len(azimuths) >= 8
    assert azimuths.pop(1) == pytest.approx(0.45, abs=1e-3)  # one report: held
    for tenths, azimuth in azimuths.items():
        # The neighbour seen from the yaw 0.05 s after the last report.
        assert azimuth == pytest.approx(0.5 - turn_rad_s * tenths / 10, abs=1e-3), tenths


def test_frames_behind_the_history_are_skipped_not_made_up(tmp_path: Path) -> None:
    s = quiet_scenario(tmp_path, latency_s=0.0)
    bridge = CameraBridge(s, {1: LINK_A, 2: LINK_A})
    # UAV 2 never reports: the first frame waits STALE_S for it, while UAV 1's clock runs
    # 2.5 times as fast and its history forgets the start.
    for k in range(300):
        bridge.receive(LINK_A, report(1, 0.01 * k, (0.01 * k, 0.0, 0.0)), 0.004 * k)
    counters = bridge.stats()["counters"]
    skipped, frames = counters["frames_skipped_no_history"], counters["frames"]
    assert skipped > 0 and frames > 0
    assert skipped + frames == 300  # every step of UAV 1's clock, once


def test_local_positions_give_the_plant_cameras_frames_to_float32(tmp_path: Path) -> None:
    streams = {"gcs": {**ALL_STREAMS_AT_100_HZ["gcs"], "local_position_ned": 100.0}}
    s = scenario(tmp_path, telemetry=streams, camera={"dropout_probability": 0.2})
    bridge = CameraBridge(s, {v.sysid: GCS for v in s.vehicles}, position="local")
    formation = Formation(s, bridge, answer_bridge=True)
    formation.run(300)
    assert len(formation.plant_frames) > 250
    assert_frames_match(formation.plant_frames, formation.bridge_frames, 1e-4, 1e-4)
    stats = bridge.stats()
    assert stats["counters"]["intervals_accepted"] == 8  # LOCAL_POSITION_NED and ATTITUDE
    assert stats["telemetry_refused"] == {}
