"""Real ground-station clients against a real-time case-1 formation: MAVSDK and MAVProxy.

Both talk to ``formation run --realtime`` exactly as users point them at it:
MAVSDK 4 (native) listening with ``udpin://``, MAVProxy headless with
``--master=udpin:`` and commands typed on its stdin. Every step waits for a
condition with a deadline; nothing relies on a sleep being long enough.
"""

from __future__ import annotations

import math
import queue
import re
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from functools import partial
from pathlib import Path
from typing import Any

import pytest

from mavlink_dialect.modes import MainMode, main_mode_of
from mavlink_dialect.ports import AUTOPILOT_COMPONENT_ID
from mavlink_dialect.setpoint import TYPE_MASK_ACCEL_ONLY as ACCEL_ONLY
from tests.support.formation_run import LiveRun, live_formation
from tests.support.mavlink_client import connected, mavlink, wait_for

pytestmark = [pytest.mark.processes, pytest.mark.clients]
SYSIDS = [1, 2, 3, 4]


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveRun]:
    with live_formation(tmp_path_factory.mktemp("clients")) as run:
        yield run


def until(condition: Callable[[], Any], timeout_s: float, what: str) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def flying(telemetry: Any) -> Any:
    """MAVSDK's latest NED velocity of a vehicle with a ground speed (a course), else None."""
    v = telemetry.velocity_ned()
    return v if math.hypot(v.north_m_s, v.east_m_s) > 0.5 else None


def test_mavsdk_discovers_every_uav_reads_position_and_attitude_and_arms_one(
    live: LiveRun,
) -> None:
    from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.telemetry import Telemetry

    # Disarm UAV 4 by force first (pymavlink, on the same port before MAVSDK takes it),
    # so that MAVSDK's arming really arms something -- but only once its companion has
    # engaged: a companion takes control on its autopilot's HEARTBEAT, and one whose
    # first HEARTBEAT shows the vehicle disarmed arms it. (The first HEARTBEAT on this
    # port can be a companion's, forwarded before the plant's first step: a disarm then
    # was undone by the companion at once, and MAVSDK's arming armed nothing.)
    with connected(f"udpin:127.0.0.1:{live.gcs_port}") as gcs:
        autopilot_4 = {"get_srcSystem": 4, "get_srcComponent": AUTOPILOT_COMPONENT_ID}
        # The companion flies UAV 4: the plant echoes the setpoint it applies, so their
        # link is open ...
        wait_for(gcs, "POSITION_TARGET_LOCAL_NED", 60, type_mask=ACCEL_ONLY, **autopilot_4)
        # ... and the next HEARTBEAT went to the companion at the same step, just before
        # this copy (both links' heartbeats are 1 Hz on one step schedule): read before
        # anything the disarm changes, it shows the companion its vehicle armed in
        # offboard, and the companion is engaged -- the pilot's disarm then stands.
        heartbeat = wait_for(gcs, "HEARTBEAT", 10, **autopilot_4)
        assert heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        assert main_mode_of(heartbeat.custom_mode) == MainMode.OFFBOARD
        gcs.mav.command_long_send(
            4, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0
        )
        ack = wait_for(gcs, "COMMAND_ACK", 10, command=mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        # Still disarmed a heartbeat period after the companion saw it disarmed: a
        # companion that re-armed it would have done so within its next control step.
        for _ in range(2):
            heartbeat = wait_for(gcs, "HEARTBEAT", 10, **autopilot_4)
            armed = heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            assert not armed, "UAV 4 armed again after its force-disarm (by its companion?)"

    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        result = sdk.add_any_connection(f"udpin://127.0.0.1:{live.gcs_port}")
        assert result == ConnectionResult.SUCCESS
        until(lambda: sdk.system_count() >= 4, 30, "four systems")
        systems = {s.get_system_id(): s for s in sdk.get_systems()}
        assert sorted(systems) == SYSIDS
        assert all(s.has_autopilot() for s in systems.values())
        telemetry = {i: Telemetry(s) for i, s in systems.items()}

        def fixed() -> dict[int, Any]:
            positions = {i: t.position() for i, t in telemetry.items()}
            known = all(math.isfinite(p.latitude_deg) for p in positions.values())
            return positions if known else {}

        first = until(fixed, 15, "a position of every UAV")
        later = until(
            lambda: (
                (p := fixed())
                and all(p[i].latitude_deg != first[i].latitude_deg for i in SYSIDS)
                and p
            ),
            15,
            "every UAV to move",
        )
        for i in SYSIDS:
            assert abs(later[i].latitude_deg - 47.397742) < 0.01
            # The body frame is the velocity frame: yaw is the course the vehicle flies,
            # which MAVSDK also has from the velocity it reports (a different message).
            velocity = until(partial(flying, telemetry[i]), 10, f"UAV {i}'s ground speed")
            course_deg = math.degrees(math.atan2(velocity.east_m_s, velocity.north_m_s))
            attitude = telemetry[i].attitude_euler()
            off_deg = (attitude.yaw_deg - course_deg + 180) % 360 - 180
            assert abs(off_deg) < 5, f"UAV {i}: yaw {attitude.yaw_deg}, course {course_deg}"
            assert attitude.roll_deg == 0.0  # the velocity frame has no bank
        until(lambda: not telemetry[4].armed(), 10, "UAV 4 to be seen disarmed")
        Action(systems[4]).arm()
        until(telemetry[4].armed, 10, "UAV 4 armed by MAVSDK")
    finally:
        sdk.destroy()


class MavProxy:
    """A headless MAVProxy whose output is read as it comes."""

    def __init__(self, port: int, log: Path, master: str | None = None) -> None:
        """Listening on ``udpin:127.0.0.1:PORT``, or connected to ``master`` if given."""
        exe = shutil.which("mavproxy.py", path=str(Path(sys.executable).parent))
        assert exe, "mavproxy.py is not installed (make test installs it)"
        self.log = log
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        master = master or f"udpin:127.0.0.1:{port}"
        self.popen = subprocess.Popen(
            [sys.executable, exe, f"--master={master}", "--no-state", "--nowait"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=log.parent,
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            self.lines.put(line.rstrip("\n"))

    def expect(self, predicate: Callable[[str], bool], timeout_s: float, what: str) -> str:
        for line in self.seen:
            if predicate(line):
                self.seen.remove(line)
                return line
        deadline = time.monotonic() + timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                line = self.lines.get(timeout=remaining)
            except queue.Empty:
                break
            if predicate(line):
                return line
            self.seen.append(line)
        self.log.write_text("\n".join(self.seen))
        raise AssertionError(f"MAVProxy did not show {what} within {timeout_s} s; see {self.log}")

    def send(self, command: str) -> None:
        assert self.popen.stdin is not None
        self.popen.stdin.write(command + "\n")
        self.popen.stdin.flush()

    def stop(self) -> None:
        if self.popen.poll() is None:
            self.send("exit")
            try:
                self.popen.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        self.log.write_text("\n".join(self.seen))
        for stream in (self.popen.stdin, self.popen.stdout):
            if stream is not None:
                stream.close()


POSITION = re.compile(r"GLOBAL_POSITION_INT \{time_boot_ms : (\d+), lat : (-?\d+), lon : (-?\d+)")


def mavproxy_position(proxy: MavProxy, sysid: int) -> tuple[int, int, int]:
    """(time_boot_ms, lat, lon) MAVProxy holds for ``sysid`` (`vehicle N`, `status`)."""
    proxy.send(f"vehicle {sysid}")
    proxy.expect(lambda line: f"Set vehicle {sysid}" in line, 20, f"vehicle {sysid} selected")
    proxy.send("status GLOBAL_POSITION_INT")
    line = proxy.expect(lambda line: POSITION.search(line) is not None, 20, "a position")
    match = POSITION.search(line)
    assert match is not None
    return int(match[1]), int(match[2]), int(match[3])


def test_mavproxy_sees_every_vehicle_move_lists_parameters_and_changes_a_mode(
    live: LiveRun, tmp_path: Path
) -> None:
    proxy = MavProxy(live.gcs_port, tmp_path / "mavproxy.log")
    try:
        for sysid in SYSIDS:
            proxy.expect(
                lambda line, s=sysid: f"Detected vehicle {s}:1 " in line, 60, f"vehicle {sysid}"
            )
        count = proxy.expect(
            lambda line: line.startswith("Received") and "parameters" in line, 60, "parameters"
        )
        assert int(count.split()[1]) == 17
        proxy.send("vehicle 2")
        proxy.expect(lambda line: "Set vehicle 2" in line, 20, "vehicle 2 selected")
        # Each vehicle has its own parameters: MAVProxy fetches vehicle 2's now.
        proxy.expect(lambda line: "Received 17 parameters" in line, 60, "vehicle 2's parameters")
        proxy.send("param show FORM_A*")
        for axis in "XYZ":
            name = f"FORM_A{axis}_MAX"
            line = proxy.expect(lambda line, n=name: n in line, 20, name)  # after a prompt, maybe
            assert float(line.split(name)[1].split()[0]) == 5.0
        proxy.send("vehicle 4")
        proxy.expect(lambda line: "Set vehicle 4" in line, 20, "vehicle 4 selected")
        proxy.send(f"mode {int(MainMode.POSCTL)}")
        proxy.expect(
            lambda line: "DO_SET_MODE: ACCEPTED" in line, 20, "the mode change acknowledged"
        )
        # The vehicle announces the change, and its HEARTBEAT carries the new custom_mode,
        # which MAVProxy shows in its prompt.
        proxy.expect(lambda line: "AP: Mode: POSCTL" in line, 20, "the announcement")
        posctl = f"Mode({MainMode.POSCTL << 16})"
        proxy.expect(lambda line: posctl in line, 20, "the new mode in the prompt")
        proxy.send(f"mode {int(MainMode.OFFBOARD)}")
        proxy.expect(lambda line: "DO_SET_MODE: ACCEPTED" in line, 20, "back to offboard")
        proxy.expect(lambda line: "AP: Mode: OFFBOARD" in line, 20, "offboard again")
        # Last: selecting each vehicle makes MAVProxy fetch its parameters too.
        for sysid in SYSIDS:
            first = mavproxy_position(proxy, sysid)
            deadline = time.monotonic() + 30
            while (later := mavproxy_position(proxy, sysid))[0] < first[0] + 1000:
                assert time.monotonic() < deadline, f"UAV {sysid}: no newer position"
            assert later[1:] != first[1:], f"UAV {sysid} does not move"
    finally:
        proxy.stop()
