"""``formation sweep``: the grid, one row per run on Dask workers, rows that equal
single ``formation run`` runs, resuming, and the report."""

from __future__ import annotations

import contextlib
import json
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from formation.config_loading import ConfigError
from formation.scenario import load_scenario_mapping
from formation.sweep_grid import apply, parse_seeds, parse_setting, sweep_runs
from formation.sweep_table import ResultsTable, read_rows
from formation.sweep_worker import METRIC_COLUMNS, run_one, summarise
from tests.support.formation_run import start_all_to_end
from tests.support.ports import free_udp_block
from tests.support.processes import FORMATION, started, wait_until
from tests.support.scenarios import CONFIGS, scenario_dict

CASE1 = CONFIGS / "case1.yaml"
DURATION_S = 12.0
"""Case 1 shortened (every UAV has settled by 3 s): the test's runs cost less."""


def sweep(out: Path, *extra: str, timeout_s: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        sweep_args(out, *extra), capture_output=True, text=True, timeout=timeout_s, check=False
    )


def sweep_args(out: Path, *extra: str) -> list[str]:
    return [*FORMATION, "sweep", str(CASE1), "--seeds", "0:3", "--set",
            "camera.latency_s=0.004,0.05", "--workers", "2", "--duration", str(DURATION_S),
            "--out", str(out), *extra]  # fmt: skip


def test_seeds_settings_and_key_paths() -> None:
    assert parse_seeds("0:3") == range(3)
    assert parse_seeds("7") == range(7, 8)
    s = parse_setting("controller.outer.a=[1, 1, 1],[2, 2, 2]")
    assert (s.key, s.values) == ("controller.outer.a", ([1, 1, 1], [2, 2, 2]))
    assert parse_setting("camera.latency_s=0.004,0.05").values == (0.004, 0.05)
    data = {"vehicles": [{"sysid": 1}, {"sysid": 2}]}
    changed = apply(data, "vehicles[1].offset_ned_m", [1, 2, 3])
    assert changed["vehicles"][1] == {"sysid": 2, "offset_ned_m": [1, 2, 3]}
    case1 = load_scenario_mapping(CASE1)  # a scenario file's lists are read as tuples
    moved = apply(case1, "vehicles[1].offset_ned_m", [-3, 2, 0])
    assert moved["vehicles"][1]["offset_ned_m"] == [-3, 2, 0]
    assert parse_setting("camera.latency_s=5e-2").values == (0.05,)
    for refused in ("seed=1,2", "camera.latency_s=0.01,0.01", "camera.latency_s=1,1.0"):
        with pytest.raises(ConfigError, match="--set"):
            parse_setting(refused)
    made = apply({}, "camera.occlusion.enabled", True)
    assert made == {"camera": {"occlusion": {"enabled": True}}}
    assert data == {"vehicles": [{"sysid": 1}, {"sysid": 2}]}  # a copy
    for bad in ("3:1", "x", "-1:2"):
        with pytest.raises(ConfigError, match="--seeds"):
            parse_seeds(bad)
    for bad in ("camera.latency_s", "=1", "camera..x=1", "a[x]=1"):
        with pytest.raises(ConfigError, match="--set"):
            parse_setting(bad)
    with pytest.raises(ConfigError, match=r"index 5 is beyond"):
        apply(data, "vehicles[5].sysid", 3)


def test_every_cell_is_validated_up_front_in_one_line() -> None:
    runs = sweep_runs(CASE1, [parse_setting("camera.latency_s=0.004,0.05")], range(3))
    assert len(runs) == 6
    assert len({r.run_id for r in runs}) == 6
    assert [r.seed for r in runs] == [0, 1, 2, 0, 1, 2]
    assert runs[3].data["camera"]["latency_s"] == 0.05
    with pytest.raises(ConfigError) as bad:
        sweep_runs(CASE1, [parse_setting("camera.latency_s=0.004,-1")], range(2))
    message = str(bad.value)
    assert "camera.latency_s=-1" in message
    assert "camera.latency_s:" in message
    assert "\n" not in message
    with pytest.raises(ConfigError, match=r"camera\.latenzy_s"):
        sweep_runs(CASE1, [parse_setting("camera.latenzy_s=1")], range(1))


def test_run_ids_do_not_depend_on_the_order_of_the_settings() -> None:
    a = sweep_runs(CASE1, [parse_setting("camera.latency_s=0.004"),
                           parse_setting("controller.outer.a=[1, 1, 1]")], range(1))  # fmt: skip
    b = sweep_runs(CASE1, [parse_setting("controller.outer.a=[1, 1, 1]"),
                           parse_setting("camera.latency_s=0.004")], range(1))  # fmt: skip
    assert [r.run_id for r in a] == [r.run_id for r in b]


def test_a_table_read_back_and_appended_to_keeps_its_values(tmp_path: Path) -> None:
    table = ResultsTable(tmp_path)
    table.append({"run_id": "a", "set:controller.outer.a": [1, 1, 1], "set:x": 0.5})
    resumed = ResultsTable(tmp_path)
    resumed.append({"run_id": "b", "set:controller.outer.a": [2, 2, 2], "set:x": 1})
    again = ResultsTable(tmp_path)
    assert [r["set:controller.outer.a"] for r in again.rows] == ["[1, 1, 1]", "[2, 2, 2]"]
    assert [r["set:x"] for r in again.rows] == [0.5, 1.0]


def test_processes_mode_flies_formation_run_and_equals_the_in_memory_rows(
    tmp_path: Path,
) -> None:
    rows = {}
    for mode in ("processes", "inmemory"):
        args = [*FORMATION, "sweep", str(CASE1), "--seeds", "0:2", "--duration", "6"]
        args += ["--workers", "2", "--mode", mode, "--out", str(tmp_path / mode), "--no-report"]
        done = subprocess.run(args, capture_output=True, text=True, timeout=300, check=False)
        assert done.returncode == 0, done.stdout + done.stderr
        rows[mode] = {
            r["seed"]: {k: r[k] for k in METRIC_COLUMNS} for r in read_rows(tmp_path / mode)
        }
    assert rows["processes"] == rows["inmemory"]
    assert len(rows["processes"]) == 2
    assert all((tmp_path / "processes" / "runs").glob("*/truth.csv"))


def test_bad_scheduler_and_workers_are_one_line(tmp_path: Path) -> None:
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "results.parquet").write_text("not parquet")
    cases = [
        (["--scheduler", "nonsense"], "--scheduler nonsense: cannot reach it", "x"),
        (["--workers", "0"], "--workers 0: at least 1", "x"),
        ([], "cannot write there", "/proc/no/sweep"),
        ([], "its results table cannot be read", str(broken)),
    ]
    for extra, said, out in cases:
        args = [*FORMATION, "sweep", str(CASE1), "--seeds", "0:1", *extra, "--out",
                str(tmp_path / out)]  # fmt: skip
        done = subprocess.run(args, capture_output=True, text=True, timeout=120, check=False)
        assert done.returncode == 2, done.stdout + done.stderr
        assert said in done.stderr.strip().splitlines()[-1], done.stderr


def test_a_run_that_raises_is_a_row_with_its_error() -> None:
    row = run_one({"run_id": "x", "cell": [["camera.latency_s", 0.1]], "seed": 4,
                   "data": {"name": "broken"}, "mode": "inmemory"})  # fmt: skip
    assert row["status"] == "error"
    assert "ValidationError" in row["error"]
    assert row["set:camera.latency_s"] == 0.1
    assert row["seed"] == 4
    assert all(row[c] is None for c in METRIC_COLUMNS)


def test_a_sweep_on_two_workers_gives_the_rows_of_single_runs_and_resumes(
    tmp_path: Path,
) -> None:
    # Two single runs (processes, lockstep) of two of the sweep's settings, flying
    # while the sweep's first invocation does.
    singles: dict[tuple[float, int], dict[str, Any]] = {
        (0.05, 2): scenario_dict(
            "case1", duration_s=DURATION_S, seed=2, camera={"latency_s": 0.05}
        ),
        (0.004, 0): scenario_dict("case1", duration_s=DURATION_S, seed=0),
    }
    jobs = [(data, f"single-{i}", "--no-plots") for i, data in enumerate(singles.values())]
    out = tmp_path / "sweep"
    futures = start_all_to_end(tmp_path, jobs)
    first = subprocess.Popen(
        sweep_args(out, "--no-report"), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    wait_until((out / "results.parquet").exists, 120, "a first row")
    first.send_signal(signal.SIGKILL)  # killed mid-sweep
    first.wait(30)
    kept = {r["run_id"]: r for r in read_rows(out)}
    assert 1 <= len(kept) < 6, len(kept)
    results = [f.result(timeout=300) for f in futures]
    done = sweep(out)
    assert done.returncode == 0, done.stdout + done.stderr
    assert f"6 runs, {len(kept)} were done already, {6 - len(kept)} ran, 0 failed" in done.stdout
    rows = read_rows(out)
    assert len(rows) == 6 and len({r["run_id"] for r in rows}) == 6
    for run_id, row in kept.items():  # the finished runs were not flown again
        assert next(r for r in rows if r["run_id"] == run_id) == row
    for (latency, seed), (run_dir, code, output) in zip(singles, results, strict=True):
        assert code == 0, output
        single = summarise(json.loads((run_dir / "metrics.json").read_text()))
        row = next(r for r in rows if r["seed"] == seed and r["set:camera.latency_s"] == latency)
        assert {k: row[k] for k in METRIC_COLUMNS} == single
    # the report: per cell, 3 runs each, every run a success
    assert "| 0.05 | 3 | 0 | 100 % |" in done.stdout
    cells = json.loads((out / "cells.json").read_text())
    assert [c["runs"] for c in cells] == [3, 3]
    assert (out / "rms_vs_value.png").stat().st_size > 5_000
    assert (out / "results.csv").read_text().count("\n") == 7  # a header and 6 rows
    again = sweep(out)  # everything done: nothing runs
    assert "6 were done already, 0 ran" in again.stdout, again.stdout + again.stderr
    other = sweep(out, "--mode", "processes")
    assert other.returncode == 2 and "holds another sweep" in other.stderr, other.stderr


def test_sweep_report_of_a_folder_that_is_no_sweep(tmp_path: Path) -> None:
    done = subprocess.run([*FORMATION, "sweep-report", str(tmp_path)], capture_output=True,
                          text=True, timeout=60, check=False)  # fmt: skip
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        f"formation sweep-report: {tmp_path}: no results.parquet: not a sweep folder"
    ]


def test_a_sweep_on_a_dask_scheduler_of_its_own(tmp_path: Path) -> None:
    """``--scheduler``: a scheduler and a worker started as a cluster's are (``dask
    scheduler``, ``dask worker``), on loopback; the rows are the local cluster's."""
    port = free_udp_block(1)  # below the ephemeral range, and free for TCP too here
    dask = [str(Path(sys.executable).with_name("dask"))]
    address = f"tcp://127.0.0.1:{port}"
    scheduler = [*dask, "scheduler", "--host", "127.0.0.1", "--port", str(port)]
    worker = [*dask, "worker", address, "--nworkers", "1", "--nthreads", "1"]
    args = [*FORMATION, "sweep", str(CASE1), "--seeds", "0:2", "--duration", "6"]
    args += ["--scheduler", address, "--out", str(tmp_path / "remote"), "--no-report"]
    with contextlib.ExitStack() as stack:
        stack.enter_context(started([*scheduler, "--no-dashboard"], tmp_path, "scheduler"))
        stack.enter_context(started([*worker, "--no-dashboard"], tmp_path, "worker"))
        remote = subprocess.run(args, capture_output=True, text=True, timeout=300, check=False)
    assert remote.returncode == 0, remote.stdout + remote.stderr
    assert f"scheduler {address}" in remote.stderr
    local = subprocess.run(
        [*FORMATION, "sweep", str(CASE1), "--seeds", "0:2", "--duration", "6", "--workers",
         "1", "--out", str(tmp_path / "local"), "--no-report"],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert local.returncode == 0, local.stdout + local.stderr

    def metrics(folder: str) -> list[dict[str, Any]]:
        rows = sorted(read_rows(tmp_path / folder), key=lambda r: r["seed"])
        return [{k: r[k] for k in ("run_id", "seed", *METRIC_COLUMNS)} for r in rows]

    assert metrics("remote") == metrics("local")
    assert len(metrics("remote")) == 2
