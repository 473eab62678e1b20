"""``formation camera`` as a process: the plant without its camera, the camera on the plant's
TCP and ground-station links, the four case-1 companions -- the formation still flies."""

from __future__ import annotations

import contextlib
import io
import json
import signal
import socket
from pathlib import Path
from typing import Any

import pytest

from formation.inmemory import InMemoryFormation
from formation.metrics import compute_metrics
from formation.run import report as run_report
from formation.run_records import statuses_from_tlog, truth_from_rows
from formation.scenario import load_scenario
from mavlink_dialect.codec import MavCodec
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.ports import CAMERA_COMPONENT_ID
from tests.support.ports import free_port_block, free_udp_block
from tests.support.processes import FORMATION, started, wait_until
from tests.support.scenarios import scenario_dict, write_scenario
from tests.test_camera_bridge import report

pytestmark = pytest.mark.processes

DURATION_S = 20.0


def _tcp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def reference_rms_m(scenario_path: Path) -> float:
    """The same scenario with the plant's own camera, in memory (the networked lockstep
    run's truth byte for byte: tests/test_inmemory_formation.py)."""
    s = load_scenario(scenario_path)
    s = s.model_copy(update={"camera": s.camera.model_copy(update={"enabled": True})})
    formation = InMemoryFormation.from_scenario(s)
    formation.run()
    plant = formation.plant
    truth = truth_from_rows(plant.truth_rows)
    statuses = statuses_from_tlog(b"".join(plant.tlog))
    metrics = compute_metrics(s, truth, statuses, plant.counters_dict(), {}, mode="lockstep")
    return float(metrics["formation_rms_error_last_10s_m"])


def test_the_camera_process_over_tcp_and_udp_flies_case1_as_the_plants_camera(
    tmp_path: Path,
) -> None:
    tcp_base = free_port_block(4)
    gcs_port = free_udp_block(1)
    data = scenario_dict(
        "case1",
        duration_s=DURATION_S,
        camera={"enabled": False},
        network={"serve_tcp": "all", "tcp_base_port": tcp_base, "tcp_port_step": 1},
    )
    path = write_scenario(tmp_path, data)
    udp = f"udp:127.0.0.1:{gcs_port}"
    vehicles = {
        1: udp,
        2: udp,
        3: f"tcp:127.0.0.1:{tcp_base + 2}",
        4: f"tcp:127.0.0.1:{tcp_base + 3}",
    }
    stats_path = tmp_path / "camera.json"
    camera_args = [*FORMATION, "camera", "--scenario", str(path), "--stats", str(stats_path)]
    for sysid, url in vehicles.items():
        camera_args += ["--vehicle", f"{sysid}={url}"]
    run_dir = tmp_path / "run"
    plant_args = [*FORMATION, "plant", "--scenario", str(path), "--lockstep"]
    plant_args += ["--out", str(run_dir), "--gcs", f"udpout:127.0.0.1:{gcs_port}"]
    with contextlib.ExitStack() as stack:
        camera = stack.enter_context(started(camera_args, tmp_path, "camera"))
        wait_until(stats_path.exists, 30, "the camera's first stats (its sockets open)")
        for sysid in vehicles:
            args = [*FORMATION, "companion", "--scenario", str(path), "--uav", str(sysid)]
            stack.enter_context(started(args, tmp_path, f"companion-{sysid}"))
        with started(plant_args, tmp_path, "plant") as plant:
            assert plant.wait(180) == 0, plant.output()
        camera.signal(signal.SIGINT)
        assert camera.wait(30) == 0, camera.output()
    stats: dict[str, Any] = json.loads(stats_path.read_text())

    # Every vehicle reported to the end on the link it was given, and was asked for
    # its streams at the camera's rate.
    for key in map(str, vehicles):
        v = stats["vehicles"][key]
        assert v["last_position_time_boot_ms"] == v["last_attitude_time_boot_ms"] == 20000, v
        assert v["intervals_acknowledged"] == 2, v
    for sysid in (3, 4):
        link = stats["links"][vehicles[sysid]]
        assert link["connects"] >= 1 and link["stream_frames"] > 0, link
        assert link["stream_discarded_bytes"] == 0, link
    # GLOBAL_POSITION_INT of UAVs 3 and 4 also comes on the ground-station link: refused
    # there, taken on TCP.
    assert stats["telemetry_refused"].get("wrong_link", 0) > 0
    # One frame per step from the first reports of every vehicle on (when that is depends
    # on how soon the camera's stream requests were answered after the plant started:
    # wall time, so only bounded generously), every neighbour of every UAV seen.
    frames = stats["frames"]
    first = stats["first_frame_step"]
    assert first is not None and first < 0.5 * DURATION_S * 100, stats
    skipped = stats["counters"].get("frames_skipped_no_history", 0)
    assert frames + skipped == round(DURATION_S * 100) - first + 1, stats
    assert stats["detections"]["detected"] >= 0.99 * 12 * frames, stats
    assert stats["runner"]["camera_datagrams_sent"] >= 0.99 * 4 * frames, stats

    counters = json.loads((run_dir / "counters.json").read_text())
    assert counters["plant"].get("camera_detections", 0) == 0  # the plant's camera was off
    assert counters["plant"].get("lockstep_missed_steps", 0) == 0
    metrics = run_report(run_dir, io.StringIO(), plots=False)
    for v in metrics["vehicles"]:
        assert v["settling_time_s"] is not None and v["settling_time_s"] < 10.0, v
    rms_m = metrics["formation_rms_error_last_10s_m"]
    reference_m = reference_rms_m(path)
    assert rms_m <= 1.5 * reference_m, (rms_m, reference_m)


def test_on_a_udpout_link_the_camera_speaks_first_asks_for_streams_and_stops_on_sigterm(
    tmp_path: Path,
) -> None:
    """Two vehicles behind one ``udpout:`` URL (a scripted autopilot here): heartbeats
    from the start, interval requests once it speaks, packets to both companions."""
    data = scenario_dict("case1", camera={"range_sigma_m": 0.0, "angle_sigma_rad": 0.0})
    data["vehicles"] = data["vehicles"][:2]
    path = write_scenario(tmp_path, data)
    s = load_scenario(path)
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.settimeout(10.0)
    companions = []
    for i in range(2):
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind((s.camera_host(i), s.camera_port(i)))
        sock.settimeout(10.0)
        companions.append(sock)
    url = f"udpout:127.0.0.1:{vehicle.getsockname()[1]}"
    stats_path = tmp_path / "camera.json"
    args = [*FORMATION, "camera", "--scenario", str(path), "--stats", str(stats_path)]
    args += ["--vehicle", f"1={url}", "--vehicle", f"2={url}"]
    codec = MavCodec(0, 0)
    try:
        with started(args, tmp_path, "camera") as camera:
            heard: dict[int, Any] = {}
            while len(heard) < 2:
                datagram, camera_address = vehicle.recvfrom(65536)
                for msg in codec.decode(datagram).messages:
                    if msg.get_type() == "HEARTBEAT":
                        heard[msg.get_srcSystem()] = msg
            assert {m.type for m in heard.values()} == {mavlink.MAV_TYPE_CAMERA}
            assert {m.get_srcComponent() for m in heard.values()} == {CAMERA_COMPONENT_ID}
            for k in range(3):
                for sysid in (1, 2):
                    vehicle.sendto(report(sysid, 0.01 * k, (3.0 * sysid, 0.0, 0.0)), camera_address)
            asked: set[tuple[int, float]] = set()
            while len(asked) < 2:
                for msg in codec.decode(vehicle.recv(65536)).messages:
                    if msg.get_type() == "COMMAND_LONG":
                        asked.add((msg.target_system, msg.param1))
            assert asked == {(1, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)} | {
                (2, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
            }
            for i, sock in enumerate(companions):
                (packet,) = codec.decode(sock.recv(65536)).messages
                assert packet.observer_sysid == i + 1 and packet.detected_sysid == 2 - i
                assert packet.range_m == pytest.approx(3.0, abs=0.011)
                assert packet.time_usec == 0  # the first frame: t = 0
            camera.signal(signal.SIGTERM)
            assert camera.wait(30) == 0, camera.output()
    finally:
        vehicle.close()
        for sock in companions:
            sock.close()
    stats = json.loads(stats_path.read_text())
    assert stats["frames"] == 3 and stats["counters"]["interval_requests"] >= 2
    assert stats["links"][url].get("unsent_no_peer", 0) == 0
