"""``formation run`` end to end: the paper's cases as networked processes, and its edges."""

from __future__ import annotations

import json
import os
import signal
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml

from formation.run_records import read_counters, read_statuses, read_truth
from formation.scenario import load_scenario
from sitl_plant.records import COUNTERS_FILE, TLOG_FILE, TRUTH_FILE
from tests.support.formation_run import RunSpec, run_all_to_end
from tests.support.processes import FORMATION, started, wait_until
from tests.support.scenarios import scenario_dict, write_scenario
from tests.test_honest_figures import assert_inputs_as_commanded, assert_paper_figures

pytestmark = pytest.mark.processes


def metrics_of(run: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((run / "metrics.json").read_text())
    return data


PAPERS_CASES = ("case1", "case2", "case3")


@pytest.fixture(scope="module")
def papers_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, int, str]]:
    """The paper's three cases, flown side by side (lockstep: the load changes nothing)."""
    tmp = tmp_path_factory.mktemp("papers")
    runs = [(scenario_dict(case, duration_s=30.0), case) for case in PAPERS_CASES]
    return dict(zip(PAPERS_CASES, run_all_to_end(tmp, runs, at_once=3), strict=True))


@pytest.mark.parametrize(
    ("case", "settle_by_s", "rms_below_m"),
    [("case1", 6.0, 0.15), ("case2", 8.0, 0.6), ("case3", 8.0, 0.7)],
)
def test_the_papers_cases_reach_their_formation(
    papers_runs: dict[str, tuple[Path, int, str]], case: str, settle_by_s: float, rms_below_m: float
) -> None:
    run, code, stdout = papers_runs[case]
    assert code == 0, stdout
    m = metrics_of(run)
    assert (m["scenario"], m["mode"], m["steps"]) == (case, "lockstep", 3000)
    assert m["late_or_missed_steps"] == 0
    for v in m["vehicles"]:  # the paper's claims
        where = f"{case} UAV {v['sysid']}"
        assert v["settling_time_s"] is not None, where
        assert v["settling_time_s"] <= settle_by_s, where
        assert v["rms_error_last_10s_m"] < rms_below_m, where
        assert v["setpoints_received"] == m["steps"], where
    assert_paper_figures(case, m)  # this project's figures, to the step
    assert_inputs_as_commanded(
        load_scenario(run / "scenario.yaml"),
        read_truth(run / TRUTH_FILE),
        read_statuses(run / TLOG_FILE),
        read_counters(run / COUNTERS_FILE),
    )
    for plot in ("trajectories_3d", "inputs", "virtual_inputs", "inner_loop_errors",
                 "position_errors", "solve_time"):  # fmt: skip
        assert (run / f"{plot}.png").stat().st_size > 10_000
    assert "settle" in stdout
    assert str(run) in stdout


def test_two_lockstep_runs_of_one_seed_are_identical_and_another_seed_is_not(
    tmp_path: Path,
) -> None:
    data = scenario_dict("case1", duration_s=4.0)
    runs: list[RunSpec] = [(data, "a", "--no-plots"), (data, "b", "--no-plots")]
    runs += [(data, "c", "--seed", "7", "--no-plots")]
    done = run_all_to_end(tmp_path, runs, at_once=3)
    for _, code, output in done:
        assert code == 0, output
    (a, _, _), (b, _, _), (c, _, out_c) = done
    assert "plots:" not in out_c and not list(c.glob("*.png"))
    truth = [(r / "truth.csv").read_bytes() for r in (a, b, c)]
    for run in (a, b):
        for sysid in (1, 2, 3, 4):
            stats = json.loads((run / f"companion-{sysid}.json").read_text())
            assert "camera_late_for_its_step" not in stats, stats
    assert truth[0] == truth[1]
    assert truth[0] != truth[2]
    assert metrics_of(c)["seed"] == 7


def processes_of(run_dir: Path) -> list[int]:
    """The plant and companion processes of a run (their command lines name its directory)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        children = (" plant ", " companion ")
        if str(run_dir) in cmdline and any(role in cmdline for role in children):
            pids.append(int(entry.name))
    return pids


def test_ctrl_c_stops_every_process_and_keeps_what_was_flown(tmp_path: Path) -> None:
    path = write_scenario(tmp_path, scenario_dict("case1", duration_s=600.0))
    run_dir = tmp_path / "interrupted"
    args = [*FORMATION, "run", str(path), "--realtime", "--out", str(run_dir)]
    args += ["--gcs", "udpout:127.0.0.1:9"]  # nobody listens: the link only sends
    with started(args, tmp_path, "run") as run:
        wait_until(lambda: (run_dir / "truth.csv").exists() and len(processes_of(run_dir)) == 5,
                   60, "the plant and four companions")  # fmt: skip
        wait_until(lambda: (run_dir / "truth.csv").stat().st_size > 200_000, 60, "some flight")
        run.signal(signal.SIGINT)
        assert run.wait(60) == 130, run.output()
    wait_until(lambda: not processes_of(run_dir), 10, "every child to be gone")
    m = metrics_of(run_dir)
    steps = m["steps"]
    assert steps > 100
    assert all(v["samples"] == steps for v in m["vehicles"])
    assert "interrupted" in run.output()
    lines = (run_dir / "truth.csv").read_text().splitlines()
    assert len(lines) == 1 + 4 * steps  # header + whole rows only
    for sysid in (1, 2, 3, 4):
        assert json.loads((run_dir / f"companion-{sysid}.json").read_text())["setpoints_sent"] > 0


BAD_INPUTS = [
    ({"unknown_key": 1}, "unknown_key: unknown key"),
    ({"dt_s": "0.01"}, "dt_s: Input should be a valid number"),
    ({"dt_s": -0.01}, "dt_s: Input should be greater than 0"),
    ({"duration_s": float("nan")}, "duration_s: Input should be a finite number"),
    ({"name": None}, "name: Input should be a valid string"),
    ({"camera": {"rate_hz": 0}}, "camera.rate_hz: Input should be greater than 0"),
    ({"start": {"armed": 1}}, "start.armed: Input should be a valid boolean"),
]


@pytest.mark.parametrize(("change", "message"), BAD_INPUTS, ids=[m for _, m in BAD_INPUTS])
@pytest.mark.parametrize("command", ["run", "check"])
def test_bad_scenarios_are_refused_in_one_line_before_anything_starts(
    tmp_path: Path, command: str, change: dict[str, Any], message: str
) -> None:
    data = scenario_dict("case1")
    data.update(change)
    path = write_scenario(tmp_path, data)
    result = subprocess.run(
        [
            *FORMATION,
            command,
            str(path),
            *(["--out", str(tmp_path / "r")] if command == "run" else []),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1, result.stderr
    assert message in result.stderr
    assert str(path) in result.stderr
    assert not (tmp_path / "r").exists()


def test_a_companion_address_is_refused_in_one_line_before_anything_starts(
    tmp_path: Path,
) -> None:
    """The companions formation run starts send from an ephemeral port: a link that takes
    one fixed address would refuse them all, and the run would fly without them."""
    data = scenario_dict("case1")
    data["vehicles"][2]["companion_address"] = "127.0.0.1:40001"
    path = write_scenario(tmp_path, data)
    result = subprocess.run(
        [*FORMATION, "run", str(path), "--out", str(tmp_path / "r")],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert result.returncode == 2, result.stdout + result.stderr
    assert result.stderr.count("\n") == 1, result.stderr
    assert f"{path}: vehicles[2].companion_address: formation run cannot fly it" in result.stderr
    assert "formation plant" in result.stderr
    assert not (tmp_path / "r").exists()


def vehicles_with(changes: dict[int, dict[str, Any]]) -> list[dict[str, Any]]:
    vehicles: list[dict[str, Any]] = scenario_dict("case1")["vehicles"]
    for index, change in changes.items():
        vehicles[index].update(change)
    return vehicles


TOPOLOGY = [
    (
        vehicles_with({1: {"reference_sysid": 9}}),
        "vehicles[1].reference_sysid: UAV 9 does not exist",
    ),
    (vehicles_with({1: {"reference_sysid": 4}, 3: {"reference_sysid": 2}}), "cycle"),
    (vehicles_with({2: {"sysid": 2}}), "vehicles[2].sysid: 2 is used twice"),
    (
        vehicles_with({1: {"offset_ned_m": [1, 2]}}),
        "vehicles[1].offset_ned_m: expected 3 numbers, got 2",
    ),
    (vehicles_with({0: {"reference_sysid": 2}}), "a leader follows the path"),
]


@pytest.mark.parametrize(("vehicles", "message"), TOPOLOGY, ids=[m for _, m in TOPOLOGY])
def test_impossible_topologies_are_refused(
    tmp_path: Path, vehicles: list[dict[str, Any]], message: str
) -> None:
    data = scenario_dict("case1", vehicles=vehicles)
    result = subprocess.run(
        [*FORMATION, "check", str(write_scenario(tmp_path, data))],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert result.returncode == 2
    assert message in result.stderr
    assert result.stderr.count("\n") == 1


def test_a_bad_override_is_blamed_on_its_flag(tmp_path: Path) -> None:
    path = write_scenario(tmp_path, scenario_dict("case1"))
    result = subprocess.run(
        [*FORMATION, "run", str(path), "--duration", "-5"],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    assert result.returncode == 2
    assert f"--duration ({path}): duration_s: Input should be greater than 0" in result.stderr


@pytest.mark.parametrize(
    ("content", "message"),
    [(None, "no such file"), ("name: [unclosed", "not valid YAML"), ("- a\n- b\n", "a mapping")],
)
def test_missing_and_unreadable_files_are_one_line_errors(
    tmp_path: Path, content: str | None, message: str
) -> None:
    path = tmp_path / "scenario.yaml"
    if content is not None:
        path.write_text(content)
    result = subprocess.run(
        [*FORMATION, "run", str(path)], capture_output=True, text=True, timeout=60, check=False
    )
    assert result.returncode == 2
    assert message in result.stderr
    assert "Traceback" not in result.stderr
    assert result.stderr.count("\n") == 1


def test_check_prints_the_bounds_and_refuses_a_path_too_aggressive(tmp_path: Path) -> None:
    ok = subprocess.run(
        [*FORMATION, "check", "configs/case2.yaml"], capture_output=True, text=True, check=False
    )
    assert ok.returncode == 0
    assert "lambda1 = sup|g'| = 2.5" in ok.stdout
    assert "can be flown" in ok.stdout
    wiggle = {"sin": [{"amplitude": 5.0, "wavenumber": 2.0}]}
    wild = scenario_dict(
        "case2", path={"x_of_t": {"poly": [0, 3.0]}, "y_of_x": wiggle, "z_of_x": {"poly": [0]}}
    )
    bad = subprocess.run(
        [*FORMATION, "check", str(write_scenario(tmp_path, wild))],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert bad.returncode == 1
    assert "CANNOT be flown" in bad.stdout


def one_line_failure(args: list[str]) -> str:
    result = subprocess.run(args, capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 2, result.stdout + result.stderr
    assert result.stderr.count("\n") == 1, result.stderr
    assert "Traceback" not in result.stderr
    return result.stderr


def test_more_bad_inputs_are_one_line_errors(tmp_path: Path) -> None:
    path = write_scenario(tmp_path, scenario_dict("case1"))
    link_port = yaml.safe_load(path.read_text())["network"]["link_base_port"]
    clash = one_line_failure(
        [*FORMATION, "run", str(path), "--realtime", "--gcs", f"udpout:127.0.0.1:{link_port + 1}",
         "--out", str(tmp_path / "never")]
    )  # fmt: skip
    assert "is also a vehicle port" in clash
    assert not (tmp_path / "never").exists()
    unresolvable = one_line_failure(
        [*FORMATION, "plant", "--scenario", str(path), "--gcs", "udpout:no.such.host.invalid:1",
         "--out", str(tmp_path / "p")]
    )  # fmt: skip
    assert "cannot resolve host 'no.such.host.invalid'" in unresolvable
    port = one_line_failure(
        [*FORMATION, "companion", "--scenario", str(path), "--uav", "2", "--camera-port", "70000"]
    )
    assert "--camera-port" in port and "less than or equal to 65535" in port
    broken = tmp_path / "broken-run"
    broken.mkdir()
    (broken / "scenario.yaml").write_text(path.read_text())
    (broken / "truth.csv").write_text("not,the,columns\n1,2,3\n")
    assert "its records cannot be read" in one_line_failure([*FORMATION, "report", str(broken)])


def test_one_port_on_two_hosts_of_one_machine_is_refused(tmp_path: Path) -> None:
    data = scenario_dict("case1", network={"host": "0.0.0.0", "link_base_port": 15541})
    path = tmp_path / "clash.yaml"
    path.write_text(yaml.safe_dump(data))
    message = one_line_failure([*FORMATION, "check", str(path)])
    assert "camera port 15541 is also the link port of vehicles[0]" in message
