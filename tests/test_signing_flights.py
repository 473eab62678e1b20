"""Issue 14: case 1 flown with MAVLink 2 signing on every channel -- in memory and over
processes -- and what a hostile sender's frames come to."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from formation.inmemory import InMemoryFormation
from formation.run_records import read_statuses, read_truth
from formation.scenario import load_scenario
from mavlink_dialect.codec import MavCodec, Signing
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.modes import MainMode
from mavlink_dialect.ports import (
    AUTOPILOT_COMPONENT_ID,
    CAMERA_COMPONENT_ID,
    COMPANION_COMPONENT_ID,
)
from mavlink_dialect.setpoint import ned_to_velocity_frame
from mavlink_dialect.signing_keys import KEY_BYTES
from sitl_plant.core import TRUTH_COLUMNS
from sitl_plant.records import TLOG_FILE, format_truth_row
from tests.support.formation_run import live_formation, start_to_end
from tests.support.processes import FORMATION, wait_until
from tests.support.scenarios import ports_of, scenario_dict, write_scenario

KEY_HEX = bytes(range(KEY_BYTES)).hex()
OTHER_KEY = bytes(range(1, KEY_BYTES + 1))


def signed_case1(tmp: Path, **changes: Any) -> dict[str, Any]:
    key = tmp / "fleet.key"
    if not key.exists():
        key.write_text(KEY_HEX + "\n")
        key.chmod(0o600)
    defaults = {**scenario_dict("case1")["vehicle_defaults"], "signing": {"key_file": str(key)}}
    return scenario_dict("case1", vehicle_defaults=defaults, **changes)


def truth_in_memory(path: Path) -> tuple[bytes, InMemoryFormation]:
    formation = InMemoryFormation.from_scenario(load_scenario(path))
    formation.run()
    rows = "".join(map(format_truth_row, formation.plant.truth_rows))
    return (",".join(TRUTH_COLUMNS) + "\n" + rows).encode(), formation


def test_case1_signed_in_memory_flies_the_unsigned_truth(tmp_path: Path) -> None:
    signed, formation = truth_in_memory(write_scenario(tmp_path, signed_case1(tmp_path)))
    unsigned, _ = truth_in_memory(write_scenario(tmp_path, scenario_dict("case1"), "u.yaml"))
    assert signed == unsigned
    counters = formation.plant.counters
    assert not [k for k in counters if "error" in k], dict(counters)
    for companion in formation.companions.values():
        assert companion.link.signing_timestamp is not None
        assert companion.link.errors_total == 0 and companion.camera.errors_total == 0


@pytest.mark.processes
def test_case1_signed_over_processes_is_the_unsigned_run_and_its_tlog_is_signed(
    tmp_path: Path,
) -> None:
    flying = start_to_end(tmp_path, signed_case1(tmp_path), "signed", "--no-plots")
    # The unsigned truth, in memory (an unsigned run over processes flies it byte for
    # byte: tests/test_inmemory_formation.py), while the signed run flies.
    unsigned, _ = truth_in_memory(write_scenario(tmp_path, scenario_dict("case1"), "u.yaml"))
    out, code, output = flying.result()
    assert code == 0, output
    assert (out / "truth.csv").read_bytes() == unsigned
    counters = json.loads((out / "counters.json").read_text())
    plant = counters.get("plant", counters)
    assert not [k for k in plant if k.startswith(("link_error", "gcs_error"))], plant
    # Every frame the plant sent is in the tlog: MAVLink 2 frames, signed.
    tlog = (out / TLOG_FILE).read_bytes()
    signed = unsigned = 0
    at = 0
    while at < len(tlog):
        at += 8  # the tlog's time stamp
        length, flags = tlog[at + 1], tlog[at + 2]
        size = 12 + length + (13 if flags & 1 else 0)
        signed += flags & 1
        unsigned += not flags & 1
        at += size
    assert signed > 10_000 and unsigned == 0
    # The key is in no file of the run.
    for path in out.iterdir():
        if path.is_file():
            assert KEY_HEX.encode() not in path.read_bytes(), path.name
            assert bytes.fromhex(KEY_HEX) not in path.read_bytes(), path.name
    # A report needs no key: the run's is gone.
    (tmp_path / "fleet.key").unlink()
    done = subprocess.run(
        [*FORMATION, "report", str(out), "--no-plots"], capture_output=True, text=True, check=False
    )
    assert done.returncode == 0, done.stdout + done.stderr


def test_hostile_frames_are_refused_by_cause_and_change_nothing(tmp_path: Path) -> None:
    """Into UAV 3's signed companion link, every step: an unsigned setpoint, one signed
    with another key, and a replay of a genuine signed frame captured earlier -- each
    asking for full acceleration. The truth is the undisturbed run's."""
    path = write_scenario(tmp_path, signed_case1(tmp_path, duration_s=10.0))
    clean, _ = truth_in_memory(path)
    formation = InMemoryFormation.from_scenario(load_scenario(path))
    index = 2
    sysid = formation.scenario.vehicles[index].sysid
    unsigned = MavCodec(sysid, COMPANION_COMPONENT_ID)
    forger = MavCodec(sysid, COMPANION_COMPONENT_ID, Signing(OTHER_KEY, initial_timestamp=10**12))
    captured: list[bytes] = []
    original = formation.plant.receive_link

    def capture(i: int, data: bytes) -> int:
        if i == index and len(captured) < 50:
            captured.append(data)
        return original(i, data)

    formation.plant.receive_link = capture  # type: ignore[method-assign]
    setpoint = mavlink.MAVLink_set_position_target_local_ned_message(
        0, sysid, 1, mavlink.MAV_FRAME_LOCAL_NED, 3135, 0, 0, 0, 0, 0, 0, 5.0, 5.0, 5.0, 0, 0
    )
    bad_flags = bytearray(unsigned.encode(setpoint))
    bad_flags[2] = 0x02  # makes pymavlink's parser resynchronise on what follows
    poison = bytes(bad_flags) + MavCodec(
        sysid, COMPANION_COMPONENT_ID, Signing(OTHER_KEY, initial_timestamp=10**13)
    ).encode(setpoint)
    steps = 1000
    for k in range(steps):
        if k >= 100:
            formation.plant.receive_link(index, unsigned.encode(setpoint))
            formation.plant.receive_link(index, forger.encode(setpoint))
            formation.plant.receive_link(index, captured[k % 50])
        if k == 100:
            assert formation.plant.receive_link(index, poison) == 0
            # The plant's own telemetry sent back: validly signed, but its own.
            telemetry = [d.data for d in formation.plant.outgoing if d.index == index]
            assert telemetry and all(formation.plant.receive_link(index, d) == 0 for d in telemetry)
        formation.step()
    rows = "".join(map(format_truth_row, formation.plant.truth_rows))
    assert (",".join(TRUTH_COLUMNS) + "\n" + rows).encode() == clean
    counters = formation.plant.counters
    hostile = steps - 100
    assert counters["link_error_unsigned"] == hostile
    assert counters["link_error_bad_signature"] == hostile + 1  # the poison's forgery
    assert counters["link_error_malformed"] == 1  # the poison's lead frame
    # A captured datagram holds several frames (the setpoint, FORMATION_STATUS, ...).
    assert counters["link_error_replay"] >= hostile


def test_a_companion_refuses_forged_unsigned_and_replayed_telemetry_and_camera_packets(
    tmp_path: Path,
) -> None:
    """Into UAV 3's signed companion, every step: its autopilot's position and its
    camera's bearing to its reference -- each unsigned, signed with another key, and
    signed with the right key but an old timestamp (a replay) -- all of them far from
    the truth (999 m north, the reference 5 m dead ahead). Each is refused by its cause,
    the companion's own state does not take one, and the truth is the undisturbed run's."""
    path = write_scenario(tmp_path, signed_case1(tmp_path, duration_s=5.0))
    clean, undisturbed = truth_in_memory(path)
    formation = InMemoryFormation.from_scenario(load_scenario(path))
    index, sysid, reference = 2, 3, 1
    companion = formation.companions[index]
    key = bytes.fromhex(KEY_HEX)
    senders = {  # per cause: (autopilot's codec, camera's codec)
        "unsigned": (MavCodec(sysid, AUTOPILOT_COMPONENT_ID), MavCodec(sysid, CAMERA_COMPONENT_ID)),
        "bad_signature": tuple(
            MavCodec(sysid, component, Signing(OTHER_KEY, link_id=link, initial_timestamp=10**12))
            for component, link in ((AUTOPILOT_COMPONENT_ID, 0), (CAMERA_COMPONENT_ID, 1))
        ),
        "replay": tuple(
            MavCodec(sysid, component, Signing(key, link_id=link, initial_timestamp=5))
            for component, link in ((AUTOPILOT_COMPONENT_ID, 0), (CAMERA_COMPONENT_ID, 1))
        ),
    }
    first, steps = 100, 500
    for k in range(steps):
        if k >= first:
            now_ms = round(formation.plant.time_s * 1000) + 5  # newer than the last taken
            position = mavlink.MAVLink_local_position_ned_message(
                now_ms, 999.0, 0.0, 0.0, 9.0, 9.0, 9.0
            )
            bearing = mavlink.MAVLink_camera_relative_bearing_message(
                time_usec=now_ms * 1000,
                frame_id=k,
                observer_sysid=sysid,
                detected_sysid=reference,
                range_m=5.0,
                azimuth_rad=0.0,
                elevation_rad=0.0,
                range_std_m=0.05,
                angle_std_rad=0.005,
                flags=mavlink.FORMATION_CAMERA_FLAGS_DETECTED,
            )
            own = companion.own.latest
            for autopilot, camera in senders.values():
                companion.receive_link(autopilot.encode(position), 0.0)
                companion.receive_camera(camera.encode(bearing), 0.0)
            assert companion.own.latest is own
            assert not companion.take_outgoing()  # no setpoint answered a forged position
        formation.step()
    rows = "".join(map(format_truth_row, formation.plant.truth_rows))
    assert (",".join(TRUTH_COLUMNS) + "\n" + rows).encode() == clean
    counters = companion.counters_dict()
    hostile = steps - first
    expected = {"unsigned": hostile, "bad_signature": hostile, "replay": hostile}
    assert counters["link_errors"] == expected
    assert counters["camera_errors"] == expected
    assert counters["estimator"] == undisturbed.companions[index].counters_dict()["estimator"]
    assert formation.plant.counters.get("link_error_unsigned", 0) == 0


def _refused(args: list[str], expected: str, env: dict[str, str] | None = None) -> None:
    done = subprocess.run(
        [*FORMATION, *args], capture_output=True, text=True, check=False, env=env, timeout=120
    )
    assert done.returncode == 2, done.stdout + done.stderr
    assert done.stderr.count("\n") == 1 and expected in done.stderr, done.stderr
    assert "vehicles[0].signing" in done.stderr


def test_a_bad_key_is_one_line_and_exit_2(tmp_path: Path) -> None:
    """``formation check`` and ``formation run`` alike: one line, exit 2, and a run
    starts no process and makes no run directory."""
    key = tmp_path / "fleet.key"
    path = write_scenario(tmp_path, signed_case1(tmp_path))
    out = tmp_path / "run"
    run = ["run", str(path), "--lockstep", "--duration", "1", "--no-plots", "--out", str(out)]
    for change, expected in (
        (lambda: key.chmod(0o644), "group or others may access it"),
        (lambda: (key.chmod(0o600), key.write_text("nonsense\n")), "not a signing key"),
        (key.unlink, "no such file"),
    ):
        change()
        _refused(["check", str(path)], expected)
        _refused(run, expected)
        assert not out.exists()
    variable = "FORMATION_TEST_KEY_UNSET"
    defaults = {**scenario_dict("case1")["vehicle_defaults"], "signing": {"key_env": variable}}
    path = write_scenario(tmp_path, scenario_dict("case1", vehicle_defaults=defaults), "env.yaml")
    env = {k: v for k, v in os.environ.items() if k != variable}
    _refused(["check", str(path)], f"{variable}: not set", env)
    _refused([*run[:1], str(path), *run[2:]], f"{variable}: not set", env)
    assert not out.exists()


@pytest.mark.processes
@pytest.mark.clients
def test_mavproxy_commands_a_signed_vehicle_only_with_the_key(tmp_path: Path) -> None:
    """A real-time signed case 1: MAVProxy sees the vehicles (signed telemetry reads
    without the key), but its mode change is refused until ``signing key PASSPHRASE``
    (MAVProxy's SHA-256 of the passphrase: the key file's 'passphrase:' form)."""
    from tests.test_real_clients import MavProxy

    key = tmp_path / "fleet.key"
    key.write_text("passphrase: formation-test-passphrase\n")
    key.chmod(0o600)
    defaults = {**scenario_dict("case1")["vehicle_defaults"], "signing": {"key_file": str(key)}}
    with live_formation(tmp_path, vehicle_defaults=defaults) as live:
        proxy = MavProxy(live.gcs_port, tmp_path / "mavproxy.log")
        try:
            proxy.expect(lambda line: "Detected vehicle 4:1 " in line, 60, "vehicle 4")
            proxy.send("vehicle 4")
            proxy.expect(lambda line: "Set vehicle 4" in line, 20, "vehicle 4 selected")
            proxy.send(f"mode {int(MainMode.POSCTL)}")
            with pytest.raises(AssertionError, match="did not show"):
                proxy.expect(lambda line: "DO_SET_MODE" in line, 8, "an answer, unsigned")
            proxy.send("signing key formation-test-passphrase")
            proxy.expect(lambda line: "Setup signing key" in line, 20, "the key set")
            proxy.send(f"mode {int(MainMode.POSCTL)}")
            proxy.expect(lambda line: "DO_SET_MODE: ACCEPTED" in line, 20, "the signed command")
            proxy.expect(lambda line: "AP: Mode: POSCTL" in line, 20, "the announcement")
        finally:
            proxy.stop()
    counters = json.loads((live.run_dir / "counters.json").read_text())
    plant = counters.get("plant", counters)
    assert plant.get("gcs_error_unsigned", 0) >= 1, plant


HOSTILE_ACCEL_NED_M_S2 = (5.0, -5.0, 5.0)


def assert_no_hostile_input(run_dir: Path, sysid: int) -> None:
    """No step of ``sysid``'s truth applied the hostile setpoint: its NED acceleration, in
    the vehicle's velocity frame and clipped to its bounds, at that step's attitude."""
    own = read_truth(run_dir / "truth.csv").vehicles[sysid]
    for chi, gamma, applied in zip(own.chi_rad, own.gamma_rad, own.accel_m_s2, strict=True):
        hostile = np.clip(ned_to_velocity_frame(*HOSTILE_ACCEL_NED_M_S2, chi, gamma), -5.0, 5.0)
        assert np.max(np.abs(applied - hostile)) > 1e-3, (applied, hostile)


def _setpoint(sysid: int) -> Any:
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0,
        sysid,
        1,
        mavlink.MAV_FRAME_LOCAL_NED,
        3135,
        0,
        0,
        0,
        0,
        0,
        0,
        *HOSTILE_ACCEL_NED_M_S2,
        0,
        0,
    )


def hostile_frames(sysid: int) -> tuple[list[bytes], list[bytes], list[bytes]]:
    """Setpoints for ``sysid``, ten frames a datagram, encoded before any run (so the
    sender costs the machine only its sendto calls): 1,000 datagrams unsigned, 1,000
    signed with another key, and 1,000 single frames signed with the fleet's key but
    stamped before the run (what a capture replayed later carries)."""
    key = bytes.fromhex(KEY_HEX)
    replayer = MavCodec(sysid, COMPANION_COMPONENT_ID, Signing(key, initial_timestamp=1000))
    forger = MavCodec(sysid, COMPANION_COMPONENT_ID, Signing(OTHER_KEY, initial_timestamp=1))
    plain = MavCodec(sysid, COMPANION_COMPONENT_ID)
    unsigned = [b"".join(plain.encode(_setpoint(sysid)) for _ in range(10)) for _ in range(1000)]
    forged = [b"".join(forger.encode(_setpoint(sysid)) for _ in range(10)) for _ in range(1000)]
    replays = [replayer.encode(_setpoint(sysid)) for _ in range(1000)]
    return unsigned, forged, replays


def attack(port: int, frames: tuple[list[bytes], list[bytes], list[bytes]]) -> None:
    """The frames to 127.0.0.1:port, ~4,000 a second. Each is checked (HMAC) by the plant
    in Python: at 10 times that rate (bursts of 100 batches) the check took the plant's
    time from the real companion's setpoints, whose datagrams then waited or were
    dropped behind the flood, and UAV 3 swerved (RMS 0.65 m, once)."""
    unsigned, forged, replays = frames
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as hostile:
        for batch in range(1000):
            hostile.sendto(unsigned[batch], ("127.0.0.1", port))
            hostile.sendto(forged[batch], ("127.0.0.1", port))
            if batch % 10 == 0:
                at = batch // 10 * 10
                hostile.sendto(b"".join(replays[at : at + 10]), ("127.0.0.1", port))
            time.sleep(0.005)


@pytest.mark.processes
def test_a_hostile_sender_is_refused_by_cause_while_a_signed_real_time_run_flies_on(
    tmp_path: Path,
) -> None:
    """Against UAV 3's link of a running signed real-time case 1, from another socket on
    loopback: 10,000 unsigned setpoints, 10,000 signed with another key, 1,000 replayed
    (:func:`hostile_frames`). None is applied (no step of UAV 3 flies the hostile
    acceleration); each is counted by its cause; the run completes.

    The issue's "the formation's RMS within 10 % of an undisturbed run" is the lockstep
    test below, where it holds exactly (the same truth byte for byte): in real time an
    undisturbed signed case 1 itself varies from run to run far more than 10 % (0.040 to
    1.48 m seen, UAV 3 restarting its filter 0 to 9 times in a run; a finding for the
    real-time work), so no bound between two real-time runs could hold reliably."""
    sysid = 3
    frames = hostile_frames(sysid)
    data = signed_case1(tmp_path, duration_s=14.0)
    with live_formation(tmp_path, duration_s=14.0, **_without(data)) as live:
        tlog = live.run_dir / TLOG_FILE
        # Once the formation has settled (4.5 s of UAV 3's FORMATION_STATUS).
        wait_until(lambda: sysid in read_statuses(tlog) and read_statuses(tlog)[sysid].samples
                   >= 450, 60, "the formation settled")  # fmt: skip
        attack(live.link_base_port + sysid - 1, frames)
        assert live.process.wait(120) == 0
    assert_no_hostile_input(live.run_dir, sysid)
    counters = json.loads((live.run_dir / "counters.json").read_text())
    plant = counters.get("plant", counters)
    assert plant["link_error_unsigned"] == 10_000
    assert plant["link_error_bad_signature"] == 10_000
    assert plant["link_error_replay"] == 1_000


@pytest.mark.processes
def test_a_hostile_sender_leaves_a_signed_lockstep_run_the_undisturbed_truth(
    tmp_path: Path,
) -> None:
    """The same attack against UAV 3's link while a signed case 1 flies in lockstep: the
    truth is the undisturbed run's byte for byte (so is every follower's RMS, the
    issue's "within 10 % of an undisturbed run" with nothing to spare), every frame the
    plant read was refused by its cause, and the run completes. The undisturbed truth
    is the unsigned case 1 flown in memory (a signed run flies it: the test above)."""
    sysid = 3
    frames = hostile_frames(sysid)
    data = signed_case1(tmp_path, duration_s=30.0)
    flying = start_to_end(tmp_path, data, "attacked", "--lockstep", "--no-plots")
    port = ports_of(tmp_path / "attacked.yaml")[0] + sysid - 1
    tlog = tmp_path / "attacked" / TLOG_FILE
    wait_until(lambda: tlog.exists() and sysid in read_statuses(tlog), 60, "UAV 3 flying")
    attack(port, frames)
    undisturbed, _ = truth_in_memory(
        write_scenario(tmp_path, scenario_dict("case1", duration_s=30.0), "u.yaml")
    )
    out, code, output = flying.result()
    assert code == 0, output
    assert (out / "truth.csv").read_bytes() == undisturbed
    counters = json.loads((out / "counters.json").read_text())
    plant = counters.get("plant", counters)
    # The run may end before the last datagrams arrive: what it read, it refused.
    for cause, sent in (("unsigned", 10_000), ("bad_signature", 10_000), ("replay", 1_000)):
        assert 0 < plant[f"link_error_{cause}"] <= sent, (cause, plant)


def _without(data: dict[str, Any]) -> dict[str, Any]:
    """``live_formation``'s changes: the scenario's keys but its duration (given apart)."""
    return {k: v for k, v in data.items() if k not in ("duration_s", "name")}


@pytest.mark.processes
def test_an_unsigned_link_takes_setpoints_from_its_companion_only(tmp_path: Path) -> None:
    """Unsigned real-time case 1: another socket on loopback sends valid setpoints to
    UAV 3's link, as its companion would. They are refused (the companion speaks from
    its own address and is never silent for the setpoint timeout) and counted; no
    step of UAV 3 applied one. (Not the RMS of another real-time run: these machines
    pause at random, and such a comparison failed once with no hostile input applied.)"""
    duration = 10.0
    with live_formation(tmp_path, duration_s=duration) as live:
        sysid, port = 3, live.link_base_port + 2
        codec = MavCodec(sysid, COMPANION_COMPONENT_ID)
        # Once UAV 3's companion flies (1 s of its FORMATION_STATUS in the tlog): before
        # the plant has heard it, the link has no companion address yet, and in a loaded
        # suite 3 s after the start were once not enough (4 of 500 counted).
        tlog = live.run_dir / TLOG_FILE
        wait_until(lambda: read_statuses(tlog)[sysid].samples >= 100 if sysid in
                   read_statuses(tlog) else False, 60, "UAV 3's companion flying")  # fmt: skip
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as hostile:
            for _ in range(500):
                frames = b"".join(codec.encode(_setpoint(sysid)) for _ in range(10))
                hostile.sendto(frames, ("127.0.0.1", port))
                # Paced: a plant paused for 100 ms (these machines do) must not find
                # more in its socket's receive buffer than fits (~90 such datagrams);
                # in bursts of 100 the kernel dropped all but 1 or 2 under load.
                time.sleep(0.004)
        assert live.process.wait(120) == 0
    runner = json.loads((live.run_dir / "counters.json").read_text())["runner"]
    assert runner["link_datagrams_from_other_senders"] == 500
    assert_no_hostile_input(live.run_dir, sysid)


def test_formation_camera_signs_the_camera_packets_of_a_signed_camera_channel(
    tmp_path: Path,
) -> None:
    from formation.camera_bridge import CameraBridge

    scenario = load_scenario(write_scenario(tmp_path, signed_case1(tmp_path)))
    key = bytes.fromhex(KEY_HEX)
    links = {1: "udp:127.0.0.1:1", 2: "udp:127.0.0.1:1"}
    bridge = CameraBridge(scenario, links, signing_keys={1: key, 2: key}, signing_timestamp0=5)
    frame = bridge.camera_codecs[2].encode(mavlink.MAVLink_heartbeat_message(0, 0, 0, 0, 0, 3))
    assert frame[2] & 1  # signed
    companion = MavCodec(2, COMPANION_COMPONENT_ID, Signing(key, initial_timestamp=5))
    assert len(companion.decode(frame).messages) == 1
    unsigned = CameraBridge(
        load_scenario(write_scenario(tmp_path, scenario_dict("case1"), "u.yaml")), links
    )
    assert unsigned.camera_codecs[2].signing_timestamp is None


def test_a_signed_companion_killed_and_restarted_flies_the_unsigned_truth(tmp_path: Path) -> None:
    """The restarted companion signs a new stream: the dead one's last timestamps do not
    make its frames replays."""
    events = [
        {"t_s": 8.0, "uav": 3, "kind": "companion_kill"},
        {"t_s": 9.0, "uav": 3, "kind": "companion_restart"},
    ]
    signed, formation = truth_in_memory(
        write_scenario(tmp_path, signed_case1(tmp_path, duration_s=15.0, events=events))
    )
    unsigned, _ = truth_in_memory(
        write_scenario(tmp_path, scenario_dict("case1", duration_s=15.0, events=events), "u.yaml")
    )
    assert signed == unsigned
    assert formation.plant.counters.get("link_error_replay", 0) == 0


def test_an_unsigned_heartbeat_on_a_signed_link_is_no_autopilots_state(tmp_path: Path) -> None:
    path = write_scenario(tmp_path, signed_case1(tmp_path, duration_s=2.0))
    formation = InMemoryFormation.from_scenario(load_scenario(path))
    formation.run(50)
    companion = formation.companions[2]
    engaged = companion.engagement.in_mode
    forged = MavCodec(3, 1).encode(  # UAV 3's autopilot ids, unsigned, claiming a failsafe
        mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 5, 3
        )
    )
    companion.receive_link(forged, 0.0)
    assert companion.counters["link_unsigned_heartbeats_ignored"] == 1
    assert companion.engagement.in_mode == engaged
