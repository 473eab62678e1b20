"""The real plant process driven by a scripted pymavlink client over loopback UDP."""

from __future__ import annotations

import contextlib
import csv
import json
import math
import signal
import socket
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from scipy.integrate import solve_ivp

from mavlink_dialect.setpoint import accel_setpoint_message, velocity_frame_to_ned
from tests.support.mavlink_client import announce, connected, mavlink
from tests.support.processes import FORMATION, started, wait_until
from tests.support.scenarios import ports_of, scenario_dict, write_scenario

pytestmark = pytest.mark.processes

Accel = tuple[float, float, float]


def one_uav(**changes: Any) -> dict[str, Any]:
    data = scenario_dict("case1", **changes)
    data["vehicles"] = [
        {
            "sysid": 1,
            "role": "leader",
            "initial": {"pos_ned_m": [0, 0, -20], "v_m_s": 2.0, "chi_deg": 0},
        }
    ]
    return data


def plant_args(path: Path, out: Path, *extra: str) -> list[str]:
    return [*FORMATION, "plant", "--scenario", str(path), "--out", str(out), *extra]


def fly(conn: Any, accel: Callable[[Any, Any], Accel | None], sysid: int = 1) -> int:
    """Answer every LOCAL_POSITION_NED + ATTITUDE pair until the plant stops sending.

    ``accel(local_position, attitude)`` gives the paper's velocity-frame input
    to command, or None to stay silent.
    """
    answered = 0
    attitude = None
    while True:
        msg = conn.recv_match(type=["LOCAL_POSITION_NED", "ATTITUDE"], blocking=True, timeout=3)
        if msg is None:
            return answered
        if msg.get_type() == "ATTITUDE":
            attitude = msg
            continue
        position = msg
        attitude = conn.recv_match(type="ATTITUDE", blocking=True, timeout=3)
        if attitude is None:
            return answered
        wanted = accel(position, attitude)
        if wanted is None:
            continue
        ned = velocity_frame_to_ned(*wanted, attitude.yaw, attitude.pitch)
        conn.mav.send(accel_setpoint_message(position.time_boot_ms, sysid, 1, ned))
        answered += 1


def truth(run: Path) -> list[dict[str, str]]:
    with open(run / "truth.csv") as f:
        return list(csv.DictReader(f))


def run_scripted(
    tmp: Path, data: dict[str, Any], accel: Callable[[Any, Any], Accel | None], name: str
) -> Path:
    path = write_scenario(tmp, data, f"{name}.yaml")
    link, _ = ports_of(path)
    out = tmp / name
    with started(plant_args(path, out, "--lockstep"), tmp, name) as plant:
        with connected(f"udpout:127.0.0.1:{link}", 1, 191) as conn:
            announce(conn)  # the step-0 telemetry follows the HEARTBEAT in its datagram
            fly(conn, accel)
        assert plant.wait(30) == 0, plant.output()
    return out


CONSTANT: Accel = (0.3, -0.1, 0.8)


def test_constant_inputs_match_an_independent_integration(tmp_path: Path) -> None:
    out = run_scripted(tmp_path, one_uav(duration_s=3.0), lambda p, a: CONSTANT, "constant")
    rows = truth(out)
    assert len(rows) == 300
    applied = np.array([[float(r[k]) for k in ("a_x_m_s2", "a_y_m_s2", "a_z_m_s2")] for r in rows])
    assert np.allclose(applied, CONSTANT, atol=1e-5)  # float32 on the wire

    def eq1(_t: float, s: np.ndarray) -> list[float]:
        _x, _y, _z, v, chi, g = s
        a_x, a_y, a_z = CONSTANT
        return [
            v * math.cos(g) * math.cos(chi),
            v * math.cos(g) * math.sin(chi),
            -v * math.sin(g),
            a_x,
            a_z / v,
            -a_y / v,
        ]

    times = np.array([float(r["t_s"]) for r in rows])
    ref = solve_ivp(
        eq1, (0, times[-1]), [0, 0, -20, 2.0, 0, 0], t_eval=times, rtol=1e-11, atol=1e-12
    )
    states = np.array(
        [
            [float(r[k]) for k in ("x_m", "y_m", "z_m", "v_m_s", "chi_rad", "gamma_rad")]
            for r in rows
        ]
    )
    assert np.abs(states - ref.y.T).max() < 1e-4


def test_a_repeated_lockstep_run_is_bit_identical(tmp_path: Path) -> None:
    def weave(position: Any, attitude: Any) -> Accel:
        return (math.sin(position.time_boot_ms / 300.0), 0.2, 2.0 * math.cos(position.x))

    data = scenario_dict("case1", duration_s=2.0)
    for v in data["vehicles"][1:]:
        v["companion"] = False  # only UAV 1 has a (scripted) companion
    first = run_scripted(tmp_path, data, weave, "a")
    second = run_scripted(tmp_path, data, weave, "b")
    assert (first / "truth.csv").read_bytes() == (second / "truth.csv").read_bytes()
    assert len(truth(first)) == 4 * 200


def test_failsafe_fires_at_the_timeout_in_lockstep(tmp_path: Path) -> None:
    data = one_uav(duration_s=3.0, lockstep={"step_timeout_s": 0.2})
    out = run_scripted(
        tmp_path, data, lambda p, a: (0.0, 0.0, 0.0) if p.time_boot_ms < 500 else None, "fs"
    )
    rows = truth(out)
    modes = {round(float(r["t_s"]), 2): r["mode"] for r in rows}
    assert modes[1.49] == "OFFBOARD"  # last setpoint at t = 0.49 s
    assert modes[1.5] == "POSCTL"
    counters = json.loads((out / "counters.json").read_text())
    assert counters["vehicles"]["1"]["failsafes"] == 1
    assert counters["vehicles"]["1"]["lockstep_misses"] == 1  # then it stops waiting for it


def tlog_messages(path: Path, msg_type: str) -> list[str]:
    """Lines of pymavlink's own mavlogdump.py for one message type."""
    result = subprocess.run(
        [sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types", msg_type, str(path)],
        capture_output=True,
        text=True,
        env={"MAVLINK20": "1", "PATH": "/usr/bin:/bin"},
        check=True,
        timeout=60,
    )
    return result.stdout.splitlines()


def test_failsafe_fires_at_the_timeout_in_real_time(tmp_path: Path) -> None:
    data = one_uav(duration_s=3.0)
    path = write_scenario(tmp_path, data)
    link, _ = ports_of(path)
    out = tmp_path / "rt"
    with started(plant_args(path, out, "--realtime"), tmp_path, "plant") as plant:
        with connected(f"udpout:127.0.0.1:{link}", 1, 191) as conn:
            announce(conn, until="LOCAL_POSITION_NED")
            fly(conn, lambda p, a: (0.0, 0.0, 0.0) if p.time_boot_ms < 800 else None)
        assert plant.wait(30) == 0, plant.output()
    sent = tlog_messages(out / "telemetry.tlog", "SET_POSITION_TARGET_LOCAL_NED")
    last_setpoint_s = (
        max(float(line.split("time_boot_ms : ")[1].split(",")[0]) for line in sent) / 1000
    )
    first_posctl = min(float(r["t_s"]) for r in truth(out) if r["mode"] == "POSCTL")
    # Setpoints are stamped with the telemetry they answer; they arrive within a step or two.
    assert 1.0 < first_posctl - last_setpoint_s <= 1.0 + 0.05


def test_garbage_on_every_port_is_counted_and_dropped(tmp_path: Path) -> None:
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(10)
    request = contextlib.closing(gcs)
    data = scenario_dict("case1", duration_s=4.0)
    data["vehicles"] = data["vehicles"][:2]
    for v in data["vehicles"]:
        v["companion"] = False
    path = write_scenario(tmp_path, data)
    link, _ = ports_of(path)
    out = tmp_path / "garbage"
    args = plant_args(path, out, "--realtime", "--gcs", f"udpout:127.0.0.1:{gcs.getsockname()[1]}")
    rng = np.random.default_rng(3)
    with request, started(args, tmp_path, "plant") as plant:
        _, plant_gcs = gcs.recvfrom(65535)
        bad_crc = bytearray(
            mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3).pack(mavlink.MAVLink(None, 1, 191))
        )
        bad_crc[-2] ^= 0xFF
        junk = [
            bytes(rng.integers(0, 256, int(n), dtype=np.uint8)) for n in rng.integers(1, 300, 40)
        ]
        for target in [("127.0.0.1", link), ("127.0.0.1", link + 1), plant_gcs]:
            for datagram in [*junk, bytes(bad_crc)]:
                gcs.sendto(datagram, target)
        with connected(f"udpout:127.0.0.1:{link + 1}", 2, 191) as conn:
            announce(conn, until="LOCAL_POSITION_NED")  # the link still works
        assert plant.wait(30) == 0, plant.output()
    counters = json.loads((out / "counters.json").read_text())["plant"]
    assert counters["link_error_bad_crc"] >= 2  # junk starting with 0xFD may fail its CRC too
    assert counters["gcs_error_bad_crc"] >= 1
    assert counters["link_datagrams_with_errors"] == 2 * 41
    assert counters["gcs_datagrams_with_errors"] == 41


def test_sigterm_stops_cleanly_with_every_record_flushed(tmp_path: Path) -> None:
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    request = contextlib.closing(gcs)
    data = one_uav(duration_s=600.0)
    data["vehicles"][0]["companion"] = False
    path = write_scenario(tmp_path, data)
    out = tmp_path / "stopped"
    port = gcs.getsockname()[1]
    args = plant_args(path, out, "--realtime", "--progress", "--gcs", f"udpout:127.0.0.1:{port}")
    with request, started(args, tmp_path, "plant") as plant:
        wait_until(lambda: "progress t=2" in plant.output(), 20, "two seconds of simulation")
        plant.signal(signal.SIGTERM)
        assert plant.wait(10) == 0
    rows = truth(out)
    assert len(rows) >= 200
    assert [float(r["t_s"]) for r in rows] == pytest.approx([i * 0.01 for i in range(len(rows))])
    counters = json.loads((out / "counters.json").read_text())
    assert counters["steps"] == len(rows)
    assert counters["runner"]["mode"] == "realtime"
    heartbeats = tlog_messages(out / "telemetry.tlog", "HEARTBEAT")
    assert len(heartbeats) == math.floor(len(rows) * 0.01) + 1  # 1 Hz from t = 0 on


def test_a_taken_port_is_a_one_line_error(tmp_path: Path) -> None:
    path = write_scenario(tmp_path, one_uav())
    link, _ = ports_of(path)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as blocker:
        blocker.bind(("127.0.0.1", link))
        result = subprocess.run(
            plant_args(path, tmp_path / "x"),
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1
    assert f"cannot bind udp 127.0.0.1:{link}" in result.stderr


def test_a_configured_companion_address_is_the_only_sender_taken_from_the_start(
    tmp_path: Path,
) -> None:
    """``companion_address``: another sender on loopback -- first to speak, and then
    answering every step as the companion does, with full acceleration -- is refused and
    counted; the plant waits for the configured address, streams to it only, and applies
    its setpoints only."""
    from mavlink_dialect.codec import MavCodec
    from mavlink_dialect.ports import COMPANION_COMPONENT_ID
    from tests.support.ports import free_udp_block

    port = free_udp_block(1)
    data = one_uav(duration_s=1.0, network={"serve_tcp": "all"})
    data["vehicles"][0]["companion_address"] = f"127.0.0.1:{port}"
    path = write_scenario(tmp_path, data)
    link, _ = ports_of(path)
    tcp = int(yaml.safe_load(path.read_text())["network"]["tcp_base_port"])
    codec = MavCodec(1, COMPANION_COMPONENT_ID)
    heartbeat = codec.encode(
        mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
        )
    )
    out = tmp_path / "configured"
    companion = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sockets = contextlib.ExitStack()
    for sock in (companion, stranger):
        sockets.enter_context(contextlib.closing(sock))
    companion.bind(("127.0.0.1", port))
    companion.settimeout(5)
    stranger.bind(("127.0.0.1", 0))
    stranger.setblocking(False)
    refused = 0
    with sockets, started(plant_args(path, out, "--lockstep"), tmp_path, "plant") as plant:
        # Its UDP link is bound once its TCP endpoint (opened after it) takes connections.
        wait_until(lambda: _connects(tcp), 20, "the plant's sockets")
        for _ in range(20):  # the first to speak: not the companion all the same
            stranger.sendto(heartbeat + codec.encode(_full(0)), ("127.0.0.1", link))
            refused += 1
        companion.sendto(heartbeat, ("127.0.0.1", link))
        done = False
        while not done:
            datagram = companion.recv(65535)
            for msg in codec.decode(datagram).messages:
                if msg.get_type() == "LOCAL_POSITION_NED":
                    stamp = int(msg.time_boot_ms)
                    if stamp == 1000:  # the end's telemetry: the plant waits for no answer
                        done = True
                        break
                    # Before the companion's answer, which the step waits for: read first.
                    stranger.sendto(codec.encode(_full(stamp)), ("127.0.0.1", link))
                    refused += 1
                    companion.sendto(
                        codec.encode(accel_setpoint_message(stamp, 1, 1, (0.0, 0.0, 0.0))),
                        ("127.0.0.1", link),
                    )
        assert plant.wait(30) == 0, plant.output()
        with pytest.raises(BlockingIOError):
            stranger.recv(65535)  # the plant never sent it a byte
    rows = truth(out)
    assert len(rows) == 100 and {r["mode"] for r in rows} == {"OFFBOARD"}
    applied = [[float(r[k]) for k in ("a_x_m_s2", "a_y_m_s2", "a_z_m_s2")] for r in rows]
    assert applied == [[0.0, 0.0, 0.0]] * 100
    counters = json.loads((out / "counters.json").read_text())
    assert counters["runner"]["link_datagrams_from_other_senders"] == refused == 20 + 100


def test_a_companion_name_that_resolves_late_is_streamed_to_from_then_on(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The plant starts although the configured companion's name does not resolve (one
    line says so), looks it up again every second, and once it resolves streams the
    vehicle's telemetry there, though that address never spoke (a fake resolver: no
    DNS)."""
    from formation.scenario import load_scenario, plant_config
    from sitl_plant.runner import PlantRunner
    from tests.support.ports import free_udp_block

    port = free_udp_block(1)
    data = one_uav(duration_s=0.5, lockstep={"startup_timeout_s": 1.5})
    data["vehicles"][0]["companion_address"] = f"companion-1:{port}"
    config = plant_config(load_scenario(write_scenario(tmp_path, data)))
    asked: list[str] = []

    def resolve(host: str) -> str:
        asked.append(host)
        if host == "companion-1" and asked.count(host) == 1:
            raise OSError("not yet")  # its container is not up at the plant's start
        return "127.0.0.1"

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as companion:
        companion.bind(("127.0.0.1", port))
        companion.setblocking(False)
        runner = PlantRunner(config, tmp_path / "late", lockstep=False, resolve=resolve)
        assert runner.run() == 0
        received = 0
        with contextlib.suppress(BlockingIOError):
            while companion.recv(65535):
                received += 1
    lines = capsys.readouterr().err.strip().splitlines()
    said = "UAV 1: companion_address: host 'companion-1' does not resolve yet"
    assert any(said in line for line in lines), lines
    assert received > 0
    summary = runner._summary()
    assert summary["companion_address_resolve_failures"] == 1
    assert asked.count("companion-1") >= 2


def test_the_tcp_endpoint_refuses_a_client_from_another_host_than_the_companions(
    tmp_path: Path,
) -> None:
    """``companion_address`` on a vehicle that serves TCP too: a client from 127.0.0.1
    (the companion is configured at 192.0.2.1) is closed at once and counted."""
    data = one_uav(network={"serve_tcp": "all"})
    data["vehicles"][0]["companion_address"] = "192.0.2.1:14541"
    path = write_scenario(tmp_path, data)
    tcp = int(yaml.safe_load(path.read_text())["network"]["tcp_base_port"])
    out = tmp_path / "refused"
    with started(plant_args(path, out, "--lockstep"), tmp_path, "plant") as plant:
        wait_until(lambda: _connects(tcp), 20, "the plant's TCP endpoint")  # refused too
        with socket.create_connection(("127.0.0.1", tcp), timeout=5) as client:
            assert client.recv(1) == b""  # closed by the plant
        plant.signal(signal.SIGTERM)
        assert plant.wait(30) == 0, plant.output()
    served = json.loads((out / "counters.json").read_text())["runner"]["tcp"]["1"]
    assert (served["clients_refused_other_host"], served["clients_accepted"]) == (2, 0)


def _full(stamp_ms: int) -> Any:
    return accel_setpoint_message(stamp_ms, 1, 1, (5.0, 5.0, 5.0))


def _connects(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.settimeout(1)
        return sock.connect_ex(("127.0.0.1", port)) == 0


def test_a_companion_listening_on_the_configured_address_is_streamed_to_and_joins(
    tmp_path: Path,
) -> None:
    """The plant waits to hear its companions before it starts, so one that waits to be
    spoken to (``formation companion --link udp:``, bound at the configured address) is
    not heard then; but once the plant starts without it, it streams there, and the
    companion (answering the last sender: the plant's link) joins and flies."""
    from tests.support.ports import free_udp_block

    port = free_udp_block(1)
    data = one_uav(duration_s=3.0, lockstep={"startup_timeout_s": 0.5})
    data["vehicles"][0]["companion_address"] = f"127.0.0.1:{port}"
    path = write_scenario(tmp_path, data)
    out = tmp_path / "own"
    companion_args = [*FORMATION, "companion", "--scenario", str(path), "--uav", "1"]
    companion_args += ["--realtime", "--link", f"udp:127.0.0.1:{port}"]
    with (
        started(companion_args, tmp_path, "companion"),
        started(plant_args(path, out, "--realtime"), tmp_path, "plant") as plant,
    ):
        assert plant.wait(60) == 0, plant.output()
    counters = json.loads((out / "counters.json").read_text())
    assert counters["vehicles"]["1"]["setpoints_accepted"] > 0, counters
    assert counters["runner"]["link_datagrams_from_other_senders"] == 0
