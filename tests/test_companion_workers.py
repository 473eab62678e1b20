"""Several companions in one process (issue 11): ``formation run --companions-per-process``.

What crosses the wire must be what one process per UAV sends, so a lockstep run with
workers flies the same truth, byte for byte, as the in-memory formation (which the
one-process-per-UAV run also equals); scripted kills drop one companion of a worker,
a restart starts it as its own process, and a worker that dies takes its companions
with it, each an unplanned death.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest

from companion.event_loop import kill_target
from formation.cli import build_parser, main
from formation.inmemory import InMemoryFormation
from formation.scenario import load_scenario
from formation.workers import AUTO_WORKERS_ABOVE_UAVS, groups, parse_per_process, per_process
from tests.support.formation_run import start_to_end
from tests.support.ports import free_udp_block
from tests.support.processes import FORMATION, started, wait_until
from tests.support.scenarios import ports_of, scenario_dict, write_scenario
from tests.test_faults_run import companion_pid, config, in_memory_truth_of

pytestmark = pytest.mark.processes


def json_of(path: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads(path.read_text())
    return data


def test_per_process_choices() -> None:
    assert parse_per_process("auto") == "auto" and parse_per_process("8") == 8
    for bad in ("0", "-1", "two", ""):
        with pytest.raises(ValueError):
            parse_per_process(bad)
    assert per_process("auto", AUTO_WORKERS_ABOVE_UAVS, cores=2) == 1
    assert per_process("auto", 64, cores=2) == 32
    assert per_process("auto", 65, cores=2) == 33
    assert per_process(8, 4) == 4  # never more than there are
    assert groups([1, 2, 3, 4, 5], 2) == [[1, 2], [3, 4], [5]]
    assert kill_target("kill 3") == 3
    odd = ("kill", "kill x", "stop 3", "kill 3 4", "kill \u00b2", "kill -3")
    assert [kill_target(s) for s in odd] == [None] * len(odd)
    with pytest.raises(ValueError):
        parse_per_process("\u00b2")  # a digit to isdigit(), not to int()


def test_the_run_flag_refuses_what_is_not_a_count(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "x.yaml", "--companions-per-process", "0"])
    assert "whole number >= 1 or 'auto'" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("extra", "said"),
    [
        (["--uav", "2"], "not --uav"),
        (["--camera-port", "9"], "not --camera-port"),
        (["--stats", "one.json"], "{sysid}"),
    ],
)
def test_a_worker_takes_its_settings_from_the_scenario_only(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], said: str
) -> None:
    path = write_scenario(tmp_path, scenario_dict("case1"))
    code = main(["companion", "--scenario", str(path), "--uavs", "2", "3", *extra])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert said in err and len(err.splitlines()) == 1, err


def test_workers_fly_the_same_truth_and_obey_scripted_kills(tmp_path: Path) -> None:
    # events.yaml kills UAV 3's companion at 15 s and restarts it at 18 s; with two
    # per process, UAV 4's companion shares its worker and must fly on meanwhile.
    data = config("events")
    flying = start_to_end(tmp_path, data, "w", "--companions-per-process", "2")
    written = tmp_path / "w.yaml"
    expected = in_memory_truth_of(written)  # while it flies: the run's scenario is this
    out, code, output = flying.result()
    assert code == 0, output
    assert "companions: 2 per process, 2 processes" in output
    assert load_scenario(out / "scenario.yaml") == load_scenario(written)
    assert (out / "truth.csv").read_bytes() == expected
    assert sorted(p.name for p in out.glob("companion-worker-*.log")) == [
        "companion-worker-1.log",
        "companion-worker-2.log",
    ]
    # the restart ran as a process of its own, with its own log
    assert "--- companion-3 restarted" in (out / "companion-3.log").read_text()
    for sysid in (1, 2, 4):  # each member wrote its own stats as its worker stopped
        assert json_of(out / f"companion-{sysid}.json")["setpoints_sent"] > 2500  # of 3000
    assert json_of(out / "companion-3.json")["setpoints_sent"] < 1300  # from 18 s on
    assert json_of(out / "companion-4.json")["reengagements"] == 1


def test_a_worker_that_dies_takes_its_companions_and_the_others_fly_on(tmp_path: Path) -> None:
    path = write_scenario(tmp_path, scenario_dict("case1", duration_s=14.0), "dies.yaml")
    out = tmp_path / "dies"
    args = [*FORMATION, "run", str(path), "--realtime", "--out", str(out), "--no-plots"]
    args += ["--gcs", f"udpout:127.0.0.1:{free_udp_block(1)}"]
    args += ["--companions-per-process", "2"]
    with started(args, tmp_path, "dies") as process:
        resolved = out / "scenario.yaml"
        worker = lambda: companion_pid(resolved, b"--uavs", 3)  # noqa: E731
        pid = wait_until(worker, 60, "the worker of UAVs 3 and 4")
        tlog = out / "telemetry.tlog"
        wait_until(lambda: tlog.exists() and tlog.stat().st_size > 0, 60, "the plant stepping")
        time.sleep(4.0)
        os.kill(pid, signal.SIGKILL)
        code = process.wait(120)
        output = process.output()
    assert code == 1, output
    line = next(s for s in output.splitlines() if s.startswith("failed:"))
    for sysid in (3, 4):  # and nothing after it: a worker's log says no last words for them
        died = rf"companion-{sysid} died \(signal SIGKILL\) at t = \d+\.\d\d s(?! \()"
        assert re.search(died, line), line
    assert "companion-1 died" not in line and "companion-2 died" not in line
    metrics = {v["sysid"]: v for v in json_of(out / "metrics.json")["vehicles"]}
    assert json_of(out / "counters.json")["steps"] == 1400  # flew its whole duration
    assert metrics[2]["final_error_m"] < 0.5, metrics[2]
    for sysid in (3, 4):
        assert metrics[sysid]["time_in_failsafe_s"] > 4.0, metrics[sysid]


def test_a_worker_started_by_hand_serves_its_uavs_until_sigterm(tmp_path: Path) -> None:
    # Without formation run: a plant and one worker for all four UAVs; on SIGTERM the
    # worker writes every member's stats.
    path = write_scenario(tmp_path, scenario_dict("case1", duration_s=2.0))
    run_dir = tmp_path / "run"
    plant = [*FORMATION, "plant", "--scenario", str(path), "--out", str(run_dir), "--lockstep"]
    stats = str(tmp_path / "companion-{sysid}.json")
    worker = [*FORMATION, "companion", "--scenario", str(path), "--uavs", "1", "2", "3", "4"]
    worker += ["--lockstep", "--stats", stats]
    with started(worker, tmp_path, "worker") as w, started(plant, tmp_path, "plant") as p:
        assert p.wait(120) == 0, p.output()
        w.signal(signal.SIGTERM)
        assert w.wait(30) == 0, w.output()
    formation = InMemoryFormation.from_scenario(load_scenario(path))
    formation.run()
    for i, companion in formation.companions.items():  # as the cores alone fly it
        sent = json_of(tmp_path / f"companion-{i + 1}.json")["setpoints_sent"]
        # and one more: the plant's telemetry after its last step, answered too (a
        # process per UAV does the same: 3001 setpoints in case 1's 3000 steps)
        assert sent == companion.setpoints_sent + 1 > 150, (i, sent)


def test_a_companion_killed_in_its_worker_writes_no_stats_and_the_others_fly_on(
    tmp_path: Path,
) -> None:
    path = write_scenario(tmp_path, scenario_dict("case1", duration_s=600.0))
    run_dir = tmp_path / "run"
    plant = [*FORMATION, "plant", "--scenario", str(path), "--out", str(run_dir), "--realtime"]
    stats = str(tmp_path / "companion-{sysid}.json")
    worker = [*FORMATION, "companion", "--scenario", str(path), "--uavs", "1", "2", "3", "4"]
    worker += ["--realtime", "--control", "--stats", stats]  # all four: the plant starts
    with started(plant, tmp_path, "plant"):
        control = subprocess.Popen(
            worker, stdin=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path
        )
        try:
            tlog = run_dir / "telemetry.tlog"
            wait_until(lambda: tlog.exists() and tlog.stat().st_size > 50_000, 60, "flying")
            assert control.stdin is not None
            control.stdin.write("kill 3\n")
            control.stdin.flush()
            time.sleep(1.0)
            assert control.poll() is None  # the worker flies on with the others
            control.send_signal(signal.SIGTERM)
            _, err = control.communicate(timeout=30)
        finally:
            if control.poll() is None:
                control.kill()
                control.wait()
    assert control.returncode == 0, err
    assert not (tmp_path / "companion-3.json").exists()  # killed: no stats, as SIGKILL
    for sysid in (1, 2, 4):
        assert json_of(tmp_path / f"companion-{sysid}.json")["setpoints_sent"] > 100


def test_a_worker_that_cannot_start_names_the_uav_and_writes_no_stats(tmp_path: Path) -> None:
    path = write_scenario(tmp_path, scenario_dict("case1"))
    _, camera_base = ports_of(path)
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", camera_base + 2))  # UAV 3's camera port
    try:
        args = [*FORMATION, "companion", "--scenario", str(path), "--uavs", "2", "3", "4"]
        args += ["--stats", str(tmp_path / "companion-{sysid}.json")]
        result = subprocess.run(
            args,
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
    finally:
        taken.close()
    assert result.returncode == 2, result.stderr
    said = [line for line in result.stderr.splitlines() if not line.startswith("---")]
    assert len(said) == 1 and said[0].startswith("formation companion: UAV 3: cannot bind udp")
    assert not list(tmp_path.glob("companion-*.json"))  # nothing flew
