"""MAVLink over URLs: the companion's ``udpout:``/``udp:``/``tcp:`` links and the plant's
TCP endpoints, in one process on loopback sockets and as real processes."""

from __future__ import annotations

import contextlib
import csv
import json
import math
import re
import select
import socket
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from companion.config import CompanionNetwork
from companion.link_transport import (
    LinkOpenError,
    LinkUrl,
    LinkUrlError,
    TcpLink,
    UdpListenLink,
    UdpOutLink,
    link_url,
    local_bind_host,
    parse_link_url,
)
from companion.runner import CompanionRunner
from formation.config_loading import validate
from formation.scenario import Scenario, companion_config
from mavlink_dialect.codec import MavCodec
from mavlink_dialect.config_base import Address
from mavlink_dialect.generated import formation as mavlink
from mavlink_dialect.ports import CAMERA_COMPONENT_ID, COMPANION_COMPONENT_ID
from mavlink_dialect.stream import FrameSplitter
from sitl_plant.config import PlantConfig, VehicleConfig
from sitl_plant.core import Channel
from sitl_plant.runner import PlantRunner
from sitl_plant.tcp_link import ReceiveLink, TcpLinkError, TcpLinks
from tests.support.ports import free_port_block, free_udp_block
from tests.support.processes import FORMATION, started, wait_until
from tests.support.scenarios import scenario_dict, write_scenario


def heartbeat_frames(count: int, sysid: int = 1, compid: int = 1) -> list[bytes]:
    """An autopilot's heartbeats by default (system id 1, component 1)."""
    codec = MavCodec(sysid, compid)
    return [
        codec.encode(mavlink.MAVLink_heartbeat_message(1, 12, 0, 0, 0, 3)) for _ in range(count)
    ]


# -- URLs ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "url"),
    [
        ("udpout:127.0.0.1:14540", LinkUrl("udpout", "127.0.0.1", 14540)),
        ("udp:0.0.0.0:14540", LinkUrl("udp", "0.0.0.0", 14540)),
        ("udpin:0.0.0.0:14541", LinkUrl("udp", "0.0.0.0", 14541)),
        ("tcp:localhost:5760", LinkUrl("tcp", "localhost", 5760)),
    ],
)
def test_link_urls_parse(text: str, url: LinkUrl) -> None:
    assert parse_link_url(text) == url


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("serial:/dev/ttyUSB0:57600", "expected udpout:HOST:PORT, udp:HOST:PORT or tcp:HOST:PORT"),
        ("127.0.0.1:5760", "expected udpout:HOST:PORT"),
        ("tcp:127.0.0.1", "has no HOST:PORT"),
        ("tcp::5760", "has no HOST:PORT"),
        ("tcp:127.0.0.1:0", "port '0' of 'tcp:127.0.0.1:0' is not a number within 1..65535"),
        ("udp:127.0.0.1:70000", "is not a number within 1..65535"),
        ("tcp:127.0.0.1:http", "is not a number within 1..65535"),
    ],
)
def test_a_bad_link_url_is_one_line(text: str, problem: str) -> None:
    with pytest.raises(LinkUrlError) as error:
        parse_link_url(text)
    assert problem in str(error.value)
    assert "\n" not in str(error.value)


def test_without_a_link_url_the_companion_sends_to_its_autopilot_address() -> None:
    assert link_url(CompanionNetwork()) == LinkUrl("udpout", "127.0.0.1", 14540)
    assert link_url(CompanionNetwork(link="tcp:10.0.0.2:5770")) == LinkUrl("tcp", "10.0.0.2", 5770)


# -- the companion's TCP link, driven by hand -----------------------------------------


def pump(link: TcpLink, now_s: float, timeout_s: float = 2.0) -> bytes | None:
    """Wait for the link's socket, then receive once (as the runner's loop does)."""
    registration = link.poll_registration()
    assert registration is not None
    poller = select.poll()
    poller.register(*registration)
    assert poller.poll(timeout_s * 1000), "the link's socket never became ready"
    return link.receive(now_s)


@pytest.fixture
def server() -> Iterator[socket.socket]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.bind(("127.0.0.1", 0))
    sock.listen(4)
    sock.settimeout(5)
    yield sock
    sock.close()


def test_a_tcp_link_hands_whole_frames_to_the_core_and_reconnects_after_a_drop(
    server: socket.socket,
) -> None:
    log: list[str] = []
    url = LinkUrl("tcp", "127.0.0.1", server.getsockname()[1])
    link = TcpLink(url, 0.0, log.append)
    try:
        # The companion's first heartbeat goes out as soon as the connection is up,
        # before the runner's poll has said so.
        wait_until(lambda: link.send(b"hello", 0.0) and link.connected, 5, "the connection")
        assert link.counters["unsent_disconnected"] == 0
        conn, _ = server.accept()
        assert conn.recv(5) == b"hello"
        first, second, third = heartbeat_frames(3)
        conn.sendall(first[:5])
        assert pump(link, 0.1) is None  # half a frame: nothing for the core yet
        conn.sendall(first[5:] + second)
        assert pump(link, 0.2) == first + second  # one read, one datagram
        conn.sendall(b"garbage" + third)
        assert pump(link, 0.3) == third
        assert link.stats()["stream_discarded_bytes"] == 7
        assert link.send(b"setpoint", 0.3)
        assert conn.recv(100) == b"setpoint"
        conn.close()
        assert pump(link, 1.0) is None
        assert not link.connected
        assert link.counters["disconnects"] == 1
        assert link.next_timer_s() == pytest.approx(1.0 + 0.1)
        assert log == [
            f"link {url}: connection closed by the autopilot; reconnecting with back-off"
        ]
        assert link.send(b"lost", 1.05)  # not an error: counted
        assert link.counters["unsent_disconnected"] == 1
        link.handle_timer(1.1)
        again, _ = server.accept()
        assert pump(link, 1.2) is None and link.connected
        assert link.counters["connects"] == 2
        assert log[-1] == f"link {url} connected again"
        again.sendall(first)
        assert pump(link, 1.3) == first
        again.close()
    finally:
        link.close()


def test_a_refused_tcp_link_is_retried_with_growing_back_off_and_logged_once() -> None:
    port = free_port_block(1)
    log: list[str] = []
    link = TcpLink(LinkUrl("tcp", "127.0.0.1", port), 0.0, log.append)
    try:
        now = 0.0
        retries = []
        for _ in range(7):
            if link.poll_registration() is not None:
                pump(link, now)  # refusal reported when the attempt ends
            due = link.next_timer_s()
            assert due is not None
            retries.append(round(due - now, 6))
            now = due
            link.handle_timer(now)
        assert retries == [0.1, 0.2, 0.4, 0.8, 1.6, 2.0, 2.0]
        assert link.counters["connect_failures"] >= 6
        assert len(log) == 1 and "connect failed (Connection refused)" in log[0]
    finally:
        link.close()


def test_udp_listen_mode_answers_whoever_sent_last() -> None:
    port = free_udp_block(1)
    link = UdpListenLink(LinkUrl("udp", "127.0.0.1", port))
    peers = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    try:
        assert link.send(b"nobody yet", 0.0)
        assert link.counters["unsent_no_peer"] == 1
        for k, peer in enumerate(peers):
            peer.settimeout(5)
            peer.sendto(b"hello %d" % k, ("127.0.0.1", port))
            wanted = b"hello %d" % k
            wait_until(lambda w=wanted: link.receive(0.0) == w, 5, f"peer {k}'s datagram")
            assert link.send(b"answer %d" % k, 0.0)
            assert peer.recv(100) == b"answer %d" % k
        assert link.counters["peer_changes"] == 2
        with pytest.raises(LinkOpenError, match=f"cannot bind udp 127.0.0.1:{port}: "):
            UdpListenLink(LinkUrl("udp", "127.0.0.1", port))
    finally:
        link.close()
        for peer in peers:
            peer.close()


# -- what the companion's link binds, and the warning ------------------------------------


def test_the_link_binds_loopback_for_a_local_autopilot_and_every_interface_else() -> None:
    assert local_bind_host(LinkUrl("udpout", "10.0.0.5", 14540), "10.0.0.5") == "0.0.0.0"
    assert local_bind_host(LinkUrl("udpout", "localhost", 14540), "127.0.0.1") == "127.0.0.1"
    assert local_bind_host(LinkUrl("udp", "0.0.0.0", 14540), "0.0.0.0") == "0.0.0.0"
    assert local_bind_host(LinkUrl("tcp", "10.0.0.5", 5760), "10.0.0.5") is None
    link = UdpOutLink(LinkUrl("udpout", "127.0.0.1", free_udp_block(1)))
    try:
        assert link.bound_host == link.sock.getsockname()[0] == "127.0.0.1"
    finally:
        link.close()


class _RemoteLink(UdpOutLink):
    """A udpout link to a remote autopilot, as ``open_link`` would open it, bound to
    loopback all the same (a test binds nothing else)."""

    def __init__(self, url: LinkUrl) -> None:
        super().__init__(LinkUrl("udpout", "127.0.0.1", url.port))
        self.url = url
        self.bound_host = local_bind_host(url, url.host)


def _companion(signing: dict[str, Any] | None) -> CompanionRunner:
    data = scenario_dict("case1", network={"host": "10.0.0.5"})
    if signing is not None:
        data["vehicle_defaults"] = {**data["vehicle_defaults"], "signing": signing}
    scenario = validate(Scenario, data, "test")
    return CompanionRunner(companion_config(scenario, 2, lockstep=True))


@pytest.mark.parametrize(
    ("signing", "warned"),
    [
        (None, True),
        ({"key_env": "FORMATION_TEST_KEY", "links": ("companion",)}, False),
        ({"key_env": "FORMATION_TEST_KEY", "links": ("camera",)}, True),
    ],
)
def test_a_companion_warns_in_one_line_of_a_link_bound_beyond_loopback_unsigned(
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    signing: dict[str, Any] | None,
    warned: bool,
) -> None:
    monkeypatch.setenv("FORMATION_TEST_KEY", bytes(range(32)).hex())
    monkeypatch.setattr("companion.runner.open_link", lambda url, now_s: _RemoteLink(url))
    runner = _companion(signing)
    runner.config = runner.config.model_copy(  # its camera socket on a free port
        update={
            "network": runner.config.network.model_copy(
                update={"camera_listen": Address(host="127.0.0.1", port=free_udp_block(1))}
            )
        }
    )
    runner.open()
    try:
        assert runner.link is not None and runner.link.bound_host == "0.0.0.0"
    finally:
        runner.close(write_stats=False)
    lines = capsys.readouterr().err.splitlines()
    expected = "UAV 2's companion's link socket binds 0.0.0.0 unsigned: anyone who reaches it"
    assert [line for line in lines if expected in line] == ([lines[0]] if warned else [])
    assert len(lines) == warned


# -- the plant's TCP endpoints, driven by hand ----------------------------------------


def vehicle(tcp_port: int) -> VehicleConfig:
    return VehicleConfig.model_validate(
        {
            "sysid": 1,
            "initial": {"pos_ned_m": [0, 0, 0]},
            "link": {"host": "127.0.0.1", "port": 1},
            "camera_to": {"host": "127.0.0.1", "port": 2},
            "tcp": {"host": "127.0.0.1", "port": tcp_port},
        }
    )


class Delivered:
    """``PlantCore.receive_link`` as a recorder: every chunk counts as one valid message."""

    def __init__(self) -> None:
        self.chunks: list[tuple[int, bytes]] = []

    def __call__(self, index: int, data: bytes) -> int:
        self.chunks.append((index, data))
        return 1


def serve(links: TcpLinks, poller: select.poll, delivered: ReceiveLink, rounds: int = 5) -> None:
    for _ in range(rounds):
        for fd, _ in poller.poll(50):
            assert links.handles(fd)
            links.on_ready(fd, delivered)


def test_the_plant_serves_several_tcp_clients_and_drops_the_one_that_does_not_read() -> None:
    port = free_port_block(1)
    links = TcpLinks([vehicle(port)])
    poller = select.poll()
    links.attach(poller)
    delivered = Delivered()
    reader = socket.create_connection(("127.0.0.1", port))
    sleeper = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sleeper.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sleeper.connect(("127.0.0.1", port))
    try:
        serve(links, poller, delivered)
        assert links.stats()["1"]["clients_connected"] == 2
        frame = heartbeat_frames(1, compid=COMPANION_COMPONENT_ID)[0]  # the companion's
        reader.sendall(frame[:6])
        serve(links, poller, delivered)
        assert delivered.chunks == []
        reader.sendall(frame[6:] + b"\x00" * 9)
        serve(links, poller, delivered)
        assert delivered.chunks == [(0, frame)]
        reader.setblocking(False)
        received = 0
        datagram = bytes(1000)
        for _ in range(20000):  # until the client that never reads is found out
            links.send(0, datagram)
            while True:
                try:
                    received += len(reader.recv(1 << 16))
                except BlockingIOError:
                    break
            if links.stats()["1"]["clients_connected"] == 1:
                break
        stats = links.stats()["1"]
        assert stats["clients_dropped_not_reading"] == 1
        assert stats["clients_connected"] == 1
        assert stats["stream_discarded_bytes"] == 9
        links.send(0, b"still here")
        reader.setblocking(True)
        reader.settimeout(5)
        tail = b""
        while not tail.endswith(b"still here"):
            tail += reader.recv(1 << 16)
        links.companion_died(0)  # the reader spoke as the companion: muted from now on
        reader.sendall(frame)
        serve(links, poller, delivered)
        assert len(delivered.chunks) == 1
        assert links.stats()["1"]["bytes_from_dead_companions"] == len(frame)
        reader.close()
        serve(links, poller, delivered)
        assert links.stats()["1"]["clients_disconnected"] == 1
        assert links.stats()["1"]["clients_connected"] == 0
    finally:
        reader.close()
        sleeper.close()
        links.close()


def test_a_tool_on_the_tcp_endpoint_is_not_muted_when_the_companion_dies(
    tmp_path: Path,
) -> None:
    """A ground-station tool (system id 255) and ``formation camera`` (the vehicle's id,
    the camera component) talk on the vehicle's TCP endpoint after its companion did.
    When the companion dies (the plant's ``companion_died``, from a supervision line),
    only the companion's connection is muted: the tool's bytes still reach the plant
    and it hears the telemetry on."""
    port = free_port_block(1)
    config = PlantConfig.model_validate(
        {
            "name": "tcp-tool",
            "dt_s": 0.01,
            "duration_s": 10.0,
            "seed": 0,
            "vehicles": (vehicle(port),),
        }
    )
    runner = PlantRunner(config, tmp_path, lockstep=True)
    links = runner.tcp = TcpLinks(config.vehicles)
    poller = select.poll()
    links.attach(poller)
    delivered: list[bytes] = []

    def receive(index: int, data: bytes) -> int:
        delivered.append(data)
        return runner.core.receive_link(index, data)

    def forward_telemetry() -> None:
        for datagram in runner.core.take_outgoing():
            if datagram.channel is Channel.LINK:
                links.send(datagram.index, datagram.data)

    (from_companion,) = heartbeat_frames(1, 1, COMPANION_COMPONENT_ID)
    (from_tool,) = heartbeat_frames(1, 255, 190)
    (from_camera,) = heartbeat_frames(1, 1, CAMERA_COMPONENT_ID)
    companion, tool, camera = (socket.create_connection(("127.0.0.1", port)) for _ in "abc")
    codec = MavCodec(255, 190)
    try:
        serve(links, poller, receive)
        companion.sendall(from_companion)
        serve(links, poller, receive)
        tool.sendall(from_tool)
        camera.sendall(from_camera)
        serve(links, poller, receive)
        assert delivered == [from_companion, from_tool, from_camera]
        assert runner.core.peer_heard[0]

        runner._control(["died", "1"])
        assert runner.core.dead == {0}
        companion.sendall(from_companion)  # until its SIGKILL lands
        tool.sendall(from_tool)
        serve(links, poller, receive)
        assert delivered[3:] == [from_tool]
        stats = links.stats()["1"]
        assert stats["bytes_from_dead_companions"] == len(from_companion)
        assert stats["clients_connected"] == 3

        runner.core.start()
        runner.core.step()
        forward_telemetry()
        tool.settimeout(5)
        heard: list[Any] = []
        while not heard:
            heard = [m for m in codec.decode(tool.recv(1 << 16)).messages if m.get_srcSystem() == 1]
        assert {m.get_srcComponent() for m in heard} == {1}  # the vehicle's telemetry
    finally:
        for sock in (companion, tool, camera):
            sock.close()
        links.close()


@pytest.mark.parametrize(
    ("sysid", "compid", "companion"),
    [
        (1, COMPANION_COMPONENT_ID, True),
        (1, 1, False),  # the autopilot
        (1, CAMERA_COMPONENT_ID, False),  # formation camera
        (255, 190, False),  # a ground-station tool
        (2, COMPANION_COMPONENT_ID, False),  # another vehicle's companion
    ],
)
def test_the_companions_connection_is_told_by_mavlink1_and_2_headers(
    sysid: int, compid: int, companion: bool
) -> None:
    from sitl_plant.tcp_link import _from_companion

    (v2,) = heartbeat_frames(1, sysid, compid)
    v1 = bytes([0xFE, 9, 0, sysid, compid, 0]) + bytes(9 + 2)  # header, payload, CRC
    (autopilot,) = heartbeat_frames(1)
    for frames in (v2, v1, autopilot + v2, v1 + autopilot):
        assert _from_companion(frames, 1) is companion
    assert not _from_companion(autopilot + autopilot, 1)


def test_a_tcp_port_in_use_is_one_line() -> None:
    port = free_port_block(1)
    taken = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    taken.bind(("127.0.0.1", port))
    taken.listen(1)
    try:
        with pytest.raises(TcpLinkError, match=f"^cannot listen on tcp 127.0.0.1:{port}: "):
            TcpLinks([vehicle(port)])
    finally:
        taken.close()


# -- processes ----------------------------------------------------------------------

DURATION_S = 16.0
"""Long enough (about 3 s of wall time here) for the visitors to come and go mid-run."""


def truth_rows(run: Path) -> list[dict[str, str]]:
    with open(run / "truth.csv") as f:
        return list(csv.DictReader(f))


def fly(tmp: Path, path: Path, name: str, tcp: dict[int, int], mid_run: Any = None) -> Path:
    """The plant and case 1's four companions in lockstep; those in ``tcp`` (sysid: port)
    on ``--link tcp:``. ``mid_run()`` runs once the plant reports progress."""
    out = tmp / name
    plant_args = [*FORMATION, "plant", "--scenario", str(path), "--out", str(out), "--progress"]
    with contextlib.ExitStack() as stack:
        plant = stack.enter_context(started(plant_args, tmp, f"{name}-plant"))
        companions = []
        for sysid in (1, 2, 3, 4):
            args = [*FORMATION, "companion", "--scenario", str(path), "--uav", str(sysid)]
            args += ["--stats", str(out / f"companion-{sysid}.json")]
            if sysid in tcp:
                args += ["--link", f"tcp:127.0.0.1:{tcp[sysid]}"]
            companions.append(stack.enter_context(started(args, tmp, f"{name}-c{sysid}")))
        if mid_run is not None:
            wait_until(lambda: "progress t=" in plant.output(), 60, "the run's progress")
            mid_run()
        assert plant.wait(120) == 0, plant.output()
        for companion in companions:
            companion.stop()  # writes its stats
            assert "Traceback" not in companion.output(), companion.output()
    return out


@pytest.mark.processes
def test_a_companion_flies_over_tcp_exactly_as_over_udp(tmp_path: Path) -> None:
    tcp_base = free_port_block(4)
    data = scenario_dict(
        "case1",
        duration_s=DURATION_S,
        network={"serve_tcp": "all", "tcp_base_port": tcp_base, "tcp_port_step": 1},
    )
    path = write_scenario(tmp_path, data)
    port_of_2 = tcp_base + 1
    seen: dict[str, Any] = {}
    garbage = bytes(range(0x80)) * 8  # no 0xFD/0xFE: every byte is garbage

    def visitors() -> None:
        """A tool that connects, reads some telemetry and leaves; one that sends garbage."""
        codec, splitter = MavCodec(255, 190), FrameSplitter()
        with socket.create_connection(("127.0.0.1", port_of_2), timeout=10) as tool:
            while "stamp_ms" not in seen:
                for msg in codec.decode(splitter.feed(tool.recv(4096))).messages:
                    if msg.get_type() == "LOCAL_POSITION_NED" and msg.get_srcSystem() == 2:
                        seen["stamp_ms"] = msg.time_boot_ms
        with socket.create_connection(("127.0.0.1", port_of_2), timeout=10) as noisy:
            noisy.sendall(garbage)

    over_tcp = fly(tmp_path, path, "tcp", {2: port_of_2}, visitors)
    over_udp = fly(tmp_path, path, "udp", {})

    # In lockstep nothing of the transport reaches the flight: the same bytes.
    assert (over_tcp / "truth.csv").read_bytes() == (over_udp / "truth.csv").read_bytes()
    assert 0 < seen["stamp_ms"] < (DURATION_S - 1.0) * 1000  # the visitors came mid-run
    counters = json.loads((over_tcp / "counters.json").read_text())
    steps = round(DURATION_S / data["dt_s"])
    assert counters["vehicles"]["2"]["setpoints_accepted"] == steps
    assert counters["vehicles"]["2"]["lockstep_misses"] == 0
    served = counters["runner"]["tcp"]["2"]
    assert served["port"] == port_of_2
    assert served["clients_accepted"] == 3  # the companion and both visitors
    assert served["clients_disconnected"] >= 2
    assert served["stream_discarded_bytes"] == len(garbage)
    assert counters["runner"]["tcp"]["1"]["clients_accepted"] == 0  # UAV 1 flew over UDP
    link = json.loads((over_tcp / "companion-2.json").read_text())["link"]
    assert link["url"] == f"tcp:127.0.0.1:{port_of_2}"
    assert link["connects"] >= 1
    assert link["stream_discarded_bytes"] == 0

    # ... and UAV 2 converged on its slot beside the leader (offset -2, 2, 0).
    last = {row["sysid"]: row for row in truth_rows(over_tcp)[-4:]}
    leader = [float(last["1"][k]) for k in ("x_m", "y_m", "z_m")]
    follower = [float(last["2"][k]) for k in ("x_m", "y_m", "z_m")]
    slot = [leader[0] - 2, leader[1] + 2, leader[2]]
    assert math.dist(follower, slot) < data["metrics"]["settle_threshold_m"]


@pytest.mark.processes
def test_a_companion_in_udp_listen_mode_answers_an_autopilot_that_sends_first(
    tmp_path: Path,
) -> None:
    from tests.support.mavlink_client import connected, wait_for
    from tests.test_companion_process import leader_config

    port = free_udp_block(2)
    config = tmp_path / "companion.yaml"
    settings = leader_config(port, port + 1)
    settings["network"]["link"] = f"udp:127.0.0.1:{port}"  # instead of the autopilot address
    config.write_text(yaml.safe_dump(settings))
    stats = tmp_path / "stats.json"
    args = [*FORMATION, "companion", "--config", str(config), "--stats", str(stats)]
    with (
        connected(f"udpout:127.0.0.1:{port}", 1, 1) as autopilot,
        started(args, tmp_path, "c") as c,
    ):

        def step(k: int) -> None:
            autopilot.mav.local_position_ned_send(10 * k, 0.01 * k, 0.0, -10.0, 1.0, 0.0, 0.0)
            autopilot.mav.attitude_send(10 * k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

        def answered() -> Any:  # the companion may still be starting: say it again
            step(0)
            return autopilot.recv_match(type="SET_POSITION_TARGET_LOCAL_NED", timeout=0.2)

        stamps = [wait_until(answered, 60, "the first setpoint").time_boot_ms]
        for k in range(1, 10):
            step(k)
            stamps.append(wait_for(autopilot, "SET_POSITION_TARGET_LOCAL_NED", 10).time_boot_ms)
        assert stamps == [10 * k for k in range(10)]
        c.stop()
    counters = json.loads(stats.read_text())
    assert counters["setpoints_sent"] == 10
    assert counters["link"]["url"] == f"udp:127.0.0.1:{port}"
    assert counters["link"]["peer_changes"] == 1


def listening(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=1).close()
    except OSError:
        return False
    return True


@pytest.mark.processes
def test_pymavlinks_tcp_client_talks_to_the_plants_tcp_endpoint(tmp_path: Path) -> None:
    from tests.support.mavlink_client import announce, connected, wait_for

    port = free_port_block(1)
    data = scenario_dict("case1", duration_s=30.0)
    data["vehicles"] = [{**data["vehicles"][0], "companion": False, "tcp_port": port}]
    path = write_scenario(tmp_path, data)
    args = [*FORMATION, "plant", "--scenario", str(path), "--out", str(tmp_path / "p")]
    with started([*args, "--realtime"], tmp_path, "plant") as plant:
        # pymavlink retries a refused connect on the same socket, which Linux then
        # reports closed: connect once the plant listens.
        wait_until(lambda: listening(port), 60, "the plant's TCP endpoint")
        with connected(f"tcp:127.0.0.1:{port}", 255, 190) as gcs:
            # The plant's link speaks once it has heard something on it (UDP or TCP).
            assert announce(gcs, until="LOCAL_POSITION_NED").get_srcSystem() == 1
            gcs.mav.param_request_read_send(1, 1, b"FORM_AX_MAX", -1)
            param = wait_for(gcs, "PARAM_VALUE", 10, param_id="FORM_AX_MAX")
            assert param.param_value == pytest.approx(5.0)
        plant.stop()
    served = json.loads((tmp_path / "p" / "counters.json").read_text())["runner"]["tcp"]["1"]
    assert served["clients_accepted"] == 2  # the probe and pymavlink
    assert served["stream_frames"] >= 1
    assert served["stream_discarded_bytes"] == 0


@pytest.mark.processes
def test_the_autopilot_flag_chooses_what_the_companion_sends(tmp_path: Path) -> None:
    from mavlink_dialect.modes import MainMode, base_mode, custom_mode
    from tests.support.mavlink_client import connected, wait_for
    from tests.test_companion_process import leader_config

    port = free_udp_block(2)
    config = tmp_path / "companion.yaml"
    config.write_text(yaml.safe_dump(leader_config(port, port + 1)))  # generic, in the file
    args = [*FORMATION, "companion", "--config", str(config), "--autopilot", "px4"]
    with connected(f"udpin:127.0.0.1:{port}", 1, 1) as autopilot, started(args, tmp_path, "c"):
        wait_for(autopilot, "HEARTBEAT", 30)
        mode = (base_mode(True, MainMode.OFFBOARD), custom_mode(MainMode.OFFBOARD))
        autopilot.mav.heartbeat_send(1, 0, *mode, 4)
        autopilot.mav.local_position_ned_send(0, 0.0, 0.0, -10.0, 1.0, 0.0, 0.0)
        autopilot.mav.attitude_send(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        setpoint = wait_for(autopilot, "SET_POSITION_TARGET_LOCAL_NED", 10)
    assert setpoint.type_mask == 3072  # PX4's position + velocity + acceleration, not 3135
    assert setpoint.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED


def one_line_failure(args: list[str]) -> str:
    result = subprocess.run(args, capture_output=True, text=True, timeout=60, check=False)
    assert result.returncode == 2, result.stdout + result.stderr
    assert result.stderr.count("\n") == 1, result.stderr
    return result.stderr


@pytest.mark.processes
def test_bad_links_and_taken_tcp_ports_are_one_line_errors(tmp_path: Path) -> None:
    path = write_scenario(tmp_path, scenario_dict("case1"))
    companion = [*FORMATION, "companion", "--scenario", str(path), "--uav", "2"]
    bad = one_line_failure([*companion, "--link", "tcp:127.0.0.1:99999"])
    assert re.fullmatch(r"formation companion: --link: port '99999' .* 1\.\.65535\n", bad)
    both = one_line_failure([*companion, "--link", "tcp:127.0.0.1:5760", "--plant-port", "1"])
    assert "--link and --plant-host/--plant-port exclude each other" in both
    port = free_port_block(1)
    data = scenario_dict("case1")
    data["vehicles"][0]["tcp_port"] = port
    path = write_scenario(tmp_path, data, "taken.yaml")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as taken:
        taken.bind(("127.0.0.1", port))
        taken.listen(1)
        failure = one_line_failure(
            [*FORMATION, "plant", "--scenario", str(path), "--out", str(tmp_path / "p")]
        )
    assert f"cannot listen on tcp 127.0.0.1:{port}: Address already in use" in failure
