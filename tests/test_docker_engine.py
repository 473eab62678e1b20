"""Formations in docker compose, on a real engine: the image as a machine without a
registry builds it, case 1 in lockstep byte for byte as on the host, and the faults a
container meets (killed, stopped, cut off its network) in real time.

Skipped, with the reason, where ``docker info`` fails (tests/support/docker.py).
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from tests.support.docker import (
    BASE_TAG,
    REPO,
    build_context,
    compose_project,
    docker,
    formation_image,
    needs_engine,
    writable_by_image,
)
from tests.support.ports import free_udp_block
from tests.support.processes import FORMATION, wait_until
from tests.support.scenarios import scenario_dict, write_scenario

pytestmark = [pytest.mark.processes, needs_engine()]

_projects = itertools.count()


def project_name() -> str:
    return f"fsitl{os.getpid()}x{next(_projects)}"


def json_of(path: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads(path.read_text())
    return data


def generate(tmp: Path, scenario: Path, image: str, *flags: str) -> Path:
    out = tmp / "compose.yaml"
    args = [*FORMATION, "compose", str(scenario), "--out", str(out), "--runs", str(tmp / "runs")]
    made = subprocess.run(
        [*args, "--image", image, *flags], capture_output=True, text=True, timeout=60, check=False
    )
    assert made.returncode == 0, made.stdout + made.stderr
    writable_by_image(tmp / "runs")
    return out


@pytest.fixture(scope="module")
def image() -> str:
    return formation_image()


def test_case1_in_compose_flies_the_host_runs_truth_byte_for_byte(
    tmp_path: Path, image: str
) -> None:
    scenario = write_scenario(tmp_path, scenario_dict("case1", duration_s=20.0))
    file = generate(tmp_path, scenario, image)
    host = subprocess.Popen(  # the same scenario on this host, at the same time
        [*FORMATION, "run", str(scenario), "--out", str(tmp_path / "host"), "--no-plots"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        with compose_project(project_name(), file) as project:
            up = project.run("up", "--no-build", "--exit-code-from", "plant", timeout_s=600)
            logs = project.logs()
        host_out, _ = host.communicate(timeout=600)
    finally:
        if host.poll() is None:
            host.kill()
            host.communicate()
    assert host.returncode == 0, host_out
    assert up.returncode == 0, up.stdout + up.stderr + logs
    run = tmp_path / "runs" / "case1"
    truth = (run / "truth.csv").read_bytes()
    assert len(truth) > 100_000
    assert truth == (tmp_path / "host" / "truth.csv").read_bytes()
    assert json_of(run / "counters.json")["steps"] == 2000
    for sysid in (1, 2, 3, 4):  # each companion wrote its record as compose stopped it
        assert json_of(run / f"companion-{sysid}.json")["setpoints_sent"] >= 2000
    # The image goes without the analysis extra: its report has no plots, says so.
    owner = f"{run.stat().st_uid}:{run.stat().st_gid}"
    inside = docker(
        "run", "--rm", "--user", owner, "-v", f"{run}:/run", image, "report", "/run",
        timeout_s=300,
    )  # fmt: skip
    assert inside.returncode == 0, inside.stdout + inside.stderr
    assert "plots: skipped (matplotlib is not installed" in inside.stdout
    in_container = json_of(run / "metrics.json")
    report = subprocess.run(
        [*FORMATION, "report", str(run)], capture_output=True, text=True, timeout=300, check=False
    )
    assert report.returncode == 0, report.stdout + report.stderr
    metrics = json_of(run / "metrics.json")
    assert metrics["vehicles"] == in_container["vehicles"]
    assert metrics["late_or_missed_steps"] == 0
    host_metrics = json_of(tmp_path / "host" / "metrics.json")
    for ours, theirs in zip(metrics["vehicles"], host_metrics["vehicles"], strict=True):
        assert ours["rms_error_last_10s_m"] == theirs["rms_error_last_10s_m"]
    assert (run / "trajectories_3d.png").stat().st_size > 10_000


def test_the_camera_as_a_container_of_its_own_sees_every_vehicle(
    tmp_path: Path, image: str
) -> None:
    """``formation compose --camera-process``: the plant's camera off, ``formation camera``
    in its own container reading every vehicle's TCP link and sending each companion
    its packets. The plumbing only: a lockstep plant does not wait for that camera, and
    on a loaded machine most of its packets reach their companion a step late
    (``camera_late_for_its_step``), which the formation does not always survive
    (docs/docker.md)."""
    scenario = write_scenario(tmp_path, scenario_dict("case1", duration_s=15.0))
    file = generate(tmp_path, scenario, image, "--camera-process")
    with compose_project(project_name(), file) as project:
        up = project.run("up", "--no-build", "--exit-code-from", "plant", timeout_s=600)
        logs = project.logs()
    assert up.returncode == 0, up.stdout + up.stderr + logs
    run = tmp_path / "runs" / "case1"
    counters = json_of(run / "counters.json")
    assert counters["steps"] == 1500
    assert counters["plant"].get("camera_detections", 0) == 0  # the plant's camera was off
    camera = json_of(run / "camera.json")
    assert camera["frames"] > 1000, camera  # one a step, once the streams were answered
    assert camera["detections"]["detected"] >= 0.99 * 12 * camera["frames"], camera
    assert camera["runner"]["camera_datagrams_sent"] >= 0.99 * 4 * camera["frames"], camera
    for sysid in (2, 3, 4):  # every follower got its packets and used them
        stats = json_of(run / f"companion-{sysid}.json")
        assert stats["measurements_accepted"] > 0.5 * 1500, stats


def test_the_checked_in_compose_file_is_valid_and_builds_without_a_registry(image: str) -> None:
    """docker/compose.yaml, as a user runs it: the base image named by
    FORMATION_BASE_IMAGE, the wheels of docker/wheels.sh (built with the image)."""
    base = {"FORMATION_BASE_IMAGE": BASE_TAG}
    checked_in = build_context() / "docker" / "compose.yaml"  # the tree's, in the copy
    assert checked_in.read_bytes() == (REPO / "docker" / "compose.yaml").read_bytes()
    with compose_project(project_name(), checked_in) as project:
        valid = project.run("config", "--quiet", env=base)
        assert valid.returncode == 0, valid.stdout + valid.stderr
        built = project.run("build", "plant", timeout_s=900, env=base)
        assert built.returncode == 0, built.stdout + built.stderr
    run = docker("run", "--rm", "formation-sitl", "check", "/opt/formation/configs/case1.yaml")
    assert run.returncode == 0 and "valid (4 UAVs" in run.stdout, run.stdout + run.stderr
    # (it tags formation-sitl, the image docker/compose.yaml names: what a user builds)


@dataclass
class FaultRun:
    run: Path
    counters: dict[str, Any]
    metrics: dict[str, Any]
    times: dict[str, float]
    """Simulation time of each fault (as the ground station last heard it)."""
    stopped_stayed_down: bool
    companion_2_restarts: int
    """Restarts docker's policy made of companion 2's container."""
    heartbeats_from: set[int]
    logs: str


class HeartbeatListener:
    """A ground station on the docker host: which vehicles' HEARTBEATs reach it, and
    the simulation time its telemetry carries (``time_boot_ms``: the plant's clock, so
    that faults done on the wall clock are placed in simulation time)."""

    def __init__(self, port: int) -> None:
        from pymavlink.dialects.v20 import common

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("0.0.0.0", port))  # the containers reach it through the bridge
        self.sock.settimeout(0.2)
        self.mav = common.MAVLink(None)
        self.mav.robust_parsing = True
        self.sysids: set[int] = set()
        self.sim_time_s = 0.0
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._listen, daemon=True)
        self.thread.start()

    def _listen(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_type() == "HEARTBEAT":
                    self.sysids.add(msg.get_srcSystem())
                boot_ms = getattr(msg, "time_boot_ms", None)
                if boot_ms is not None:
                    self.sim_time_s = max(self.sim_time_s, boot_ms / 1000.0)

    def wait_for_sim_time(self, t_s: float, timeout_s: float = 120.0) -> float:
        wait_until(lambda: self.sim_time_s >= t_s, timeout_s, f"simulation time {t_s} s")
        return self.sim_time_s

    def close(self) -> None:
        self._stop.set()
        self.thread.join(5)
        self.sock.close()


def _companion_pid(container: str) -> int:
    """The companion process of a container: the child of docker's init."""
    init = int(docker("inspect", "-f", "{{.State.Pid}}", container).stdout.strip())
    children = Path(f"/proc/{init}/task/{init}/children").read_text().split()
    return int(children[0])


def _network(container: str) -> str:
    found = docker("inspect", "-f", "{{range $k, $v := .NetworkSettings.Networks}}{{$k}}{{end}}",
                   container)  # fmt: skip
    assert found.returncode == 0, found.stderr
    return found.stdout.strip()


@pytest.fixture(scope="module")
def fault_run(tmp_path_factory: pytest.TempPathFactory, image: str) -> Iterator[FaultRun]:
    """Case 1 in real time, 40 s, restart on failure, companions that take their vehicle
    back after its failsafe: at ~8 s companion 2's process is
    killed from the host and companion 3's container is ``docker kill``-ed (then started
    again with ``compose start``); at ~20 s companion 4's container is cut off its network
    for 2 s. A ground station listens on the docker host."""
    tmp = tmp_path_factory.mktemp("compose-faults")
    data = scenario_dict(
        "case1",
        duration_s=40.0,
        supervision={"restart": "on_failure"},
        engagement={"reengage_after_failsafe": True},  # as configs/events.yaml
    )
    scenario = write_scenario(tmp, data)
    gcs_port = free_udp_block(1)
    file = generate(tmp, scenario, image, "--realtime", "--gcs-port", str(gcs_port))
    listener = HeartbeatListener(gcs_port)
    run = tmp / "runs" / "case1"
    times: dict[str, float] = {}
    try:
        with compose_project(project_name(), file) as project:
            up = project.run("up", "--no-build", "--detach", timeout_s=300)
            assert up.returncode == 0, up.stdout + up.stderr
            plant, two, three, four = (
                project.container(s) for s in ("plant", "companion-2", "companion-3", "companion-4")
            )
            network = _network(four)
            listener.wait_for_sim_time(8.0)
            pid = _companion_pid(two)
            times["companion-2 killed"] = listener.sim_time_s
            os.kill(pid, signal.SIGKILL)
            times["companion-3 docker kill"] = listener.sim_time_s
            assert docker("kill", three).returncode == 0
            time.sleep(3.0)
            state = docker("inspect", "-f", "{{.State.Running}}", three).stdout.strip()
            stopped_stayed_down = state == "false"
            started = project.run("start", "companion-3")
            assert started.returncode == 0, started.stdout + started.stderr
            times["companion-3 started"] = listener.sim_time_s
            listener.wait_for_sim_time(20.0)
            times["companion-4 disconnected"] = listener.sim_time_s
            cut = docker("network", "disconnect", network, four)
            assert cut.returncode == 0, cut.stderr
            time.sleep(2.0)
            back = docker("network", "connect", "--alias", "companion-4", network, four)
            assert back.returncode == 0, back.stderr
            times["companion-4 reconnected"] = listener.sim_time_s  # once it is back
            restarts = docker("inspect", "-f", "{{.RestartCount}}", two).stdout.strip()
            waited = docker("wait", plant, timeout_s=120)
            assert waited.stdout.strip() == "0", waited.stdout + waited.stderr
            stop = project.run("stop", "--timeout", "10")  # the companions write their records
            assert stop.returncode == 0, stop.stderr
            logs = project.logs()
    finally:
        listener.close()
    report = subprocess.run(
        [*FORMATION, "report", str(run), "--no-plots"],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert report.returncode == 0, report.stdout + report.stderr + logs
    yield FaultRun(
        run,
        json_of(run / "counters.json"),
        json_of(run / "metrics.json"),
        times,
        stopped_stayed_down,
        int(restarts),
        listener.sysids,
        logs,
    )


def _failsafes(fault: FaultRun, sysid: int) -> list[list[float | None]]:
    intervals: list[list[float | None]] = fault.counters["vehicles"][str(sysid)][
        "failsafe_intervals_s"
    ]
    return intervals


def test_a_companion_killed_from_the_host_is_restarted_by_its_policy_and_rejoins(
    fault_run: FaultRun,
) -> None:
    """SIGKILL of the companion process: the container exits 137, docker's
    ``on-failure`` policy starts it again, the new process takes the vehicle back."""
    assert fault_run.companion_2_restarts == 1  # its policy, not a restart by hand
    killed = fault_run.times["companion-2 killed"]
    ((start, end),) = _failsafes(fault_run, 2)
    assert start is not None and end is not None, fault_run.logs
    assert killed < start < killed + 3.0  # the setpoint timeout, in real time
    assert end < 38.0  # re-engaged, well before the end
    m = {v["sysid"]: v for v in fault_run.metrics["vehicles"]}
    assert m[2]["final_error_m"] < 1.0, m[2]
    for sysid in (1, 3, 4):
        assert m[sysid]["final_error_m"] < 1.0, m[sysid]  # the others flew on


def test_a_docker_killed_companion_stays_down_until_compose_starts_it(
    fault_run: FaultRun,
) -> None:
    """Docker applies no restart policy to a container that ``docker kill`` stopped
    (a manual stop); ``docker compose start`` brings it back, and it rejoins."""
    assert fault_run.stopped_stayed_down
    killed = fault_run.times["companion-3 docker kill"]
    ((start, end),) = _failsafes(fault_run, 3)
    assert start is not None and end is not None, fault_run.logs
    assert killed < start < killed + 3.0
    assert end > fault_run.times["companion-3 started"]  # only the new process re-engaged


def test_a_companion_cut_off_its_network_for_2_s_fails_safe_and_reengages(
    fault_run: FaultRun,
) -> None:
    cut, back = (fault_run.times[f"companion-4 {w}"] for w in ("disconnected", "reconnected"))
    ((start, end),) = _failsafes(fault_run, 4)
    assert start is not None and end is not None, fault_run.logs
    assert cut < start < back + 1.0
    assert back - 1.0 < end < back + 8.0  # (back: when the connect command returned)
    stats = json_of(fault_run.run / "companion-4.json")
    assert stats["reengagements"] >= 1
    assert stats["send_errors"] > 0  # its sends failed while it was cut off, counted


def test_the_ground_station_on_the_docker_host_hears_every_vehicle(fault_run: FaultRun) -> None:
    assert {1, 2, 3, 4} <= fault_run.heartbeats_from
