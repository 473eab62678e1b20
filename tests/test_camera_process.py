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
from formation.metrics import compute_metrics, statuses_from_tlog, truth_from_rows
from formation.run import report
from formation.scenario import load_scenario
from tests.support.ports import free_udp_block
from tests.support.processes import FORMATION, started, wait_until
from tests.support.scenarios import scenario_dict, write_scenario

pytestmark = pytest.mark.processes

DURATION_S = 20.0


def free_tcp_block(count: int) -> int:
    """First of ``count`` consecutive ports free for UDP (the helper's) and for TCP."""
    for _ in range(50):
        base = free_udp_block(count)
        if all(_tcp_free(port) for port in range(base, base + count)):
            return base
    raise RuntimeError(f"no block of {count} free TCP ports")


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
    tcp_base = free_tcp_block(4)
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
        assert link["tcp_connects"] >= 1 and link["stream"]["frames"] > 0, link
        assert link["stream"]["discarded_bytes"] == 0, link
    # GLOBAL_POSITION_INT of UAVs 3 and 4 also comes on the ground-station link: refused
    # there, taken on TCP.
    assert stats["telemetry_refused"].get("wrong_link", 0) > 0
    # One frame per step from the first reports on, every neighbour of every UAV seen.
    frames = stats["frames"]
    assert 0.9 * DURATION_S * 100 < frames <= DURATION_S * 100 + 1, stats
    assert stats["detections"]["detected"] >= 0.99 * 12 * frames, stats
    assert stats["runner"]["camera_datagrams_sent"] >= 0.99 * 4 * frames, stats

    counters = json.loads((run_dir / "counters.json").read_text())
    assert counters["plant"].get("camera_detections", 0) == 0  # the plant's camera was off
    assert counters["plant"].get("lockstep_missed_steps", 0) == 0
    metrics = report(run_dir, io.StringIO(), plots=False)
    for v in metrics["vehicles"]:
        assert v["settling_time_s"] is not None and v["settling_time_s"] < 10.0, v
    rms_m = metrics["formation_rms_error_last_10s_m"]
    reference_m = reference_rms_m(path)
    assert rms_m <= 1.5 * reference_m, (rms_m, reference_m)
