"""``formation bench`` says what its figures are: flight and command wall time, how
camera arrival was timed, the companion core's time per step, the loopback costs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from formation import bench, loopback, workers
from formation.config_loading import load_mapping


def result(mode: str, stamps: frozenset[str] = frozenset(), **changes: Any) -> bench.BenchResult:
    figures = {"p50": 10.0, "p99": 20.0, "max": 30.0}
    fields: dict[str, Any] = {
        "label": "case1",
        "uavs": 4,
        "mode": mode,
        "steps": 1000,
        "wall_s": 2.0,
        "command_wall_s": 8.0,
        "latency_us": figures,
        "core_us": figures,
        "solve_us": figures,
        "late_or_missed": 0,
        "arrival_stamps": stamps,
    }
    fields.update(changes)
    return bench.BenchResult(**fields)


def test_the_table_gives_the_flights_and_the_commands_real_time_factor() -> None:
    text = bench.format_results([result("processes", frozenset({"kernel_receive"}))], 0.01)
    header, row = text.splitlines()[:2]
    assert "flight s" in header
    assert "command s" in header
    cells = row.split()
    assert cells[4:9] == ["2.00", "500", "5.0", "8.00", "1.2"]  # 10 s flown in 2 s, in 8 s
    assert "the whole run, start-up and shutdown included" in text


@pytest.mark.parametrize(
    ("stamp", "said"),
    [
        ("kernel_receive", "the kernel's receive timestamp of the camera datagram (SO_TIMESTAMPNS"),
        ("recv_return", "the return of recvmsg (no kernel receive timestamps"),
    ],
)
def test_the_table_says_how_camera_arrival_was_timed(stamp: str, said: str) -> None:
    text = bench.format_results(
        [result("processes", frozenset({stamp})), result("one process")], 0.01
    )
    notes = [line for line in text.splitlines() if line.startswith("cam->sp:")]
    assert len(notes) == 1
    assert said in notes[0]


def test_a_run_without_companion_stats_claims_no_arrival_clock() -> None:
    text = bench.format_results([result("one process")], 0.01)
    assert "cam->sp:" not in text


def test_the_one_process_run_times_the_companion_core_per_step() -> None:
    data = load_mapping(bench.CONFIGS / "case1.yaml")
    data["duration_s"] = 0.2
    r = bench.bench_in_memory("case1", data)
    assert r.steps == 20
    assert r.core_us["p50"] is not None
    assert r.solve_us["p50"] is not None
    # The core's calls include the solve, and more (decoding, encoding).
    assert r.core_us["p50"] > r.solve_us["p50"]
    assert r.command_wall_s >= r.wall_s > 0.0


def test_a_loopback_exchange_gives_a_round_trip_longer_than_its_send() -> None:
    cost = loopback.measure((0, 0), 0.0)
    assert cost.idle_s == 0.0
    assert 0.0 < cost.send_us < cost.round_trip_us
    text = loopback.format_costs([cost])
    assert "round trip us" in text
    assert text.splitlines()[-1].split()[:3] == [*cost.placement.split(), "none"]


def test_memory_and_start_up_of_process_runs_are_tabled_and_in_the_json() -> None:
    runs = [
        result(
            "processes",
            companion_peak_mb=47.6,
            companion_ready_s=0.42,
            plant_peak_mb=80.2,
            per_process=4,
            start_s=1.5,
        ),
        result("one process"),
    ]
    text = bench.format_results(runs, 0.01)
    table = text.split("\n\n")[-1].splitlines()
    assert "companion MB" in table[0]
    # how, companion MB, MB per UAV (4 companions in the process), ready, start, plant MB
    assert table[1].split()[-7:] == ["processes", "x4", "48", "11.9", "0.42", "1.50", "80"]
    assert len(table) == 3  # the one-process run has no process figures
    data = json.loads(bench.results_json(runs, 0.01))
    first, second = data["runs"]
    assert (first["companion_peak_mb"], first["companion_ready_s"]) == (47.6, 0.42)
    assert first["real_time_factor"] == pytest.approx(5.0)  # 1000 steps of 10 ms in 2 s
    assert second["companion_peak_mb"] is None


def test_a_companion_reports_its_start_up_and_peak_memory() -> None:
    from mavlink_dialect.process_stats import peak_resident_kb, process_age_s

    age = process_age_s()
    assert age is not None and 0.0 < age < 24 * 3600.0  # this test process
    assert peak_resident_kb() > 1000


PEAK_PROBE = """
import sys
from pathlib import Path
from mavlink_dialect.process_stats import peak_resident_kb
print(peak_resident_kb())
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/status")
def test_a_process_peak_memory_is_its_own_not_its_parents() -> None:
    # Linux carries ru_maxrss across execve: a small child of a big parent reported the
    # parent's peak (every process formation run starts reported formation run's).
    ballast = bytearray(300 * 1024 * 1024)
    ballast[::4096] = b"\x01" * len(range(0, len(ballast), 4096))
    result = subprocess.run(
        [sys.executable, "-c", PEAK_PROBE], capture_output=True, text=True, check=True
    )
    del ballast
    assert int(result.stdout) < 200 * 1024


def test_late_steps_are_tabled_as_a_fraction_of_the_steps() -> None:
    runs = [result("real time", late_or_missed=5)]  # 5 of 1000 steps ran late
    row = bench.format_results(runs, 0.01).splitlines()[1].split()
    assert row[-2:] == ["5", "0.50"]
    assert json.loads(bench.results_json(runs, 0.01))["runs"][0]["late_fraction"] == 0.005


def test_a_formation_larger_than_mavlink_system_ids_allow_is_refused_before_flying(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from formation.cli import main

    code = main(["bench", "--scenarios", "--uavs", "8", "256", "--out", str(tmp_path)])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert "--uavs 256: a generated formation has 1..250 UAVs" in err and "\n" not in err
    assert not list(tmp_path.iterdir())  # nothing flown
    assert bench.generated_scenario(250, 1.0)["vehicles"][-1]["sysid"] == 250


def test_each_companions_per_process_size_is_flown_once_per_scenario(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(workers, "usable_cores", lambda: 2)
    four = bench.generated_scenario(4, 1.0)
    assert bench._sizes(four, [1, "auto", 4, 8]) == [1, 4]  # auto is 1, 8 is all four
    sizes = bench._sizes(bench.generated_scenario(64, 1.0), [1, "auto", 4])
    assert sizes == [1, 32, 4]  # auto: one worker per core
