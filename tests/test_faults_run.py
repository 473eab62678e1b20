"""Issue 9 over real processes: impaired links, scripted events, a companion killed from outside."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from formation.fault_metrics import recovery_s
from formation.inmemory import InMemoryFormation
from formation.metrics import position_errors
from formation.run_records import read_statuses, read_truth
from formation.scenario import load_scenario, load_scenario_mapping
from mavlink_dialect.generated import formation as mavlink
from sitl_plant.core import TRUTH_COLUMNS
from sitl_plant.records import format_truth_row
from tests.support.formation_run import RunSpec, run_to_end, start_all_to_end
from tests.support.ports import free_udp_block
from tests.support.processes import FORMATION, started, wait_until
from tests.support.scenarios import CONFIGS, scenario_dict, write_scenario

pytestmark = pytest.mark.processes


def config(name: str) -> dict[str, Any]:
    """``configs/<name>.yaml`` with its base merged in."""
    return load_scenario_mapping(CONFIGS / f"{name}.yaml")


def json_of(path: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads(path.read_text())
    return data


def by_sysid(metrics: dict[str, Any]) -> dict[int, dict[str, Any]]:
    return {v["sysid"]: v for v in metrics["vehicles"]}


def in_memory_truth(run_dir: Path) -> bytes:
    """The truth trace of the run directory's scenario flown in one process, no sockets."""
    return in_memory_truth_of(run_dir / "scenario.yaml")


def in_memory_truth_of(scenario: Path) -> bytes:
    """The truth trace of a scenario file flown in one process, no sockets."""
    formation = InMemoryFormation.from_scenario(load_scenario(scenario))
    rows = []
    for _ in range(formation.plant.config.steps):
        formation.step()
        rows.extend(formation.plant.truth_rows)
        formation.plant.truth_rows.clear()
    return (",".join(TRUTH_COLUMNS) + "\n" + "".join(map(format_truth_row, rows))).encode()


def test_impaired_links_fly_the_formation_lose_what_they_say_and_repeat(tmp_path: Path) -> None:
    data = config("impaired-links")
    gcs = ("--gcs", f"udpout:127.0.0.1:{free_udp_block(1)}")  # so the gcs links carry traffic
    runs: list[RunSpec] = [
        (data, "a", *gcs, "--no-plots"),
        (data, "b", *gcs, "--duration", "8", "--no-plots"),
    ]
    flying = start_all_to_end(tmp_path, runs)  # side by side
    expected = in_memory_truth_of(tmp_path / "a.yaml")  # meanwhile
    (a, code_a, out_a), (b, code_b, out_b) = (run.result() for run in flying)
    assert (code_a, code_b) == (0, 0), out_a + out_b
    rerun = (b / "truth.csv").read_bytes()  # lockstep: a shorter rerun is a prefix
    truth = (a / "truth.csv").read_bytes()
    assert len(rerun) > 300_000 and truth.startswith(rerun)
    assert load_scenario(a / "scenario.yaml") == load_scenario(tmp_path / "a.yaml")
    assert truth == expected  # the whole run, as the cores alone fly it
    m = json_of(a / "metrics.json")
    assert m["settle_threshold_m"] == 1.0
    assert m["late_or_missed_steps"] == 0  # a lost or late answer never stalls a step
    for v in m["vehicles"]:
        assert v["settling_time_s"] is not None and v["settling_time_s"] <= 6.0, v
    assert m["formation_rms_error_last_10s_m"] <= 0.15
    links = json_of(a / "counters.json")["links"]
    for sysid in ("1", "2", "3", "4"):
        for name in ("camera", "uplink", "downlink", "gcs"):
            c = links[sysid][name]
            assert c["sent"] > 1000, (sysid, name, c)
            assert 0.17 <= c["lost_random"] / c["sent"] <= 0.23, (sysid, name, c)
            assert c["duplicated"] > 0, (sysid, name, c)
            assert 0.01 <= c["delay_s"]["p50"] <= 0.05, (sysid, name, c)
            assert c["delay_s"]["max"] <= 0.05 + 1e-9, (sysid, name, c)


def test_scripted_events_fail_over_and_recover_and_equal_the_in_memory_run(
    tmp_path: Path,
) -> None:
    data = config("events")
    runs: list[RunSpec] = [(data, "a", "--no-plots"), (data, "b", "--duration", "20", "--no-plots")]
    flying = start_all_to_end(tmp_path, runs)  # side by side
    expected = in_memory_truth_of(tmp_path / "a.yaml")  # meanwhile
    (a, code_a, out_a), (b, code_b, out_b) = (run.result() for run in flying)
    assert (code_a, code_b) == (0, 0), out_a + out_b
    truth = (a / "truth.csv").read_bytes()
    assert truth.startswith((b / "truth.csv").read_bytes())
    # One process, no sockets, the same cores: kill and restart land on the same step.
    assert load_scenario(a / "scenario.yaml") == load_scenario(tmp_path / "a.yaml")
    assert truth == expected
    assert json_of(a / "metrics.json")["late_or_missed_steps"] == 0

    counters = json_of(a / "counters.json")["vehicles"]
    dt = 0.01
    ((start4, end4),) = counters["4"]["failsafe_intervals_s"]
    assert abs(start4 - (12.0 + 1.0)) <= dt + 1e-9  # outage from 12 s, COM_OF_LOSS_T 1 s
    assert 13.5 < end4 <= 13.5 + 1.5  # re-engaged after the outage (1 Hz heartbeat)
    ((start3, end3),) = counters["3"]["failsafe_intervals_s"]
    assert abs(start3 - (15.0 + 1.0)) <= dt + 1e-9  # killed at 15 s
    assert end3 is not None and end3 >= 18.0  # the restarted companion took control back

    scenario = load_scenario(a / "scenario.yaml")
    t = read_truth(a / "truth.csv")
    errors = position_errors(scenario, t)
    for sysid, e in errors.items():
        back = recovery_s(e, 18.0, 1.0)
        assert back is not None and back <= 8.0, (sysid, back)
    # UAV 4 keeps tracking UAV 3 while UAV 3's companion is dead: it sees it every step
    # and keeps its place behind it (within the 1 m band; UAV 3 turns at its failsafe)
    three, four = t.vehicles[3], t.vehicles[4]
    during = (four.t_s >= 15.0) & (four.t_s < 18.0)
    offset = np.array(scenario.vehicles[3].offset_ned_m)
    to_three = np.linalg.norm(four.pos_ned_m[during] - three.pos_ned_m[during] - offset, axis=1)
    assert to_three.max() < 1.0, to_three.max()
    status = read_statuses(a / "telemetry.tlog")[4]
    window = (status.t_s >= 15.0) & (status.t_s < 18.0)
    assert window.sum() == 300
    assert (status.state[window] == mavlink.FORMATION_STATE_TRACKING).all()
    m = by_sysid(json_of(a / "metrics.json"))
    assert m[2]["time_coasting_s"] > 0.5 and m[2]["time_lost_s"] > 0.5  # 2 s blind camera
    assert abs(m[3]["time_in_failsafe_s"] - (end3 - start3)) < 1e-6
    assert [e["kind"] for e in m[3]["events"]] == ["companion_kill", "companion_restart"]
    stats3 = json_of(a / "companion-3.json")  # the restarted process wrote it
    assert stats3["setpoints_sent"] < 1300  # from 18 s on
    assert json_of(a / "companion-4.json")["reengagements"] == 1


def test_a_restart_over_lossy_uplinks_stays_exact(tmp_path: Path) -> None:
    """While the plant waits for a restarted companion (a new process takes half a second
    or more), the others must not send what no step paces into their lossy uplinks: the
    plant gives them their telemetry again every 0.5 s (the keepalive itself is unit-tested
    in test_faults_units.py; a start under 0.5 s needs none)."""
    events = [
        {"t_s": 2.0, "uav": 3, "kind": "companion_kill"},
        {"t_s": 2.5, "uav": 3, "kind": "companion_restart"},
    ]
    data = scenario_dict("case1", duration_s=5.0, links={"uplink": {"loss": 0.2}}, events=events)
    out, code, output = run_to_end(tmp_path, data, "lossy", "--no-plots")
    assert code == 0, output
    assert (out / "truth.csv").read_bytes() == in_memory_truth(out)
    counters = json_of(out / "counters.json")
    assert counters["plant"]["companions_rejoined"] == 1
    # The wait for the new process (its start: ~0.5 s here, more on a loaded machine)
    # gave each of the three others its telemetry again every 0.5 s.
    (wait_s,) = counters["runner"]["rejoin_waits_s"]
    rounds = math.floor(wait_s / 0.5)
    keepalives = counters["plant"].get("lockstep_keepalives", 0)
    assert 3 * max(0, rounds - 1) <= keepalives <= 3 * (rounds + 1), (wait_s, keepalives)


def process_pid(role: bytes, scenario: Path, *extra: bytes) -> int | None:
    """The ``formation ROLE --scenario SCENARIO ...`` process whose arguments end so."""
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            args = Path(f"/proc/{entry}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if role in args and str(scenario).encode() in args:
            i = args.index(role)
            if all(a in args[i:] for a in extra):
                return int(entry)
    return None


def companion_pid(scenario: Path, flag: bytes, sysid: int) -> int | None:
    """The ``formation companion --scenario SCENARIO`` process whose ``flag`` (``--uav``,
    or a worker's ``--uavs``) is followed by ``sysid``."""
    pid = process_pid(b"companion", scenario, flag, str(sysid).encode())
    if pid is None:
        return None
    args = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    return pid if args[args.index(flag) + 1] == str(sysid).encode() else None


def _kill_companion_2(tmp: Path, data: dict[str, Any], name: str) -> tuple[Path, int, str]:
    path = write_scenario(tmp, data, f"{name}.yaml")
    out = tmp / name
    args = [*FORMATION, "run", str(path), "--realtime", "--out", str(out), "--no-plots"]
    args += ["--gcs", f"udpout:127.0.0.1:{free_udp_block(1)}"]
    with started(args, tmp, name) as process:
        resolved = out / "scenario.yaml"
        pid = wait_until(lambda: companion_pid(resolved, b"--uav", 2), 60, "companion 2 started")
        tlog = out / "telemetry.tlog"  # written from the first step on
        wait_until(lambda: tlog.exists() and tlog.stat().st_size > 0, 60, "the plant stepping")
        time.sleep(5.0)
        os.kill(pid, signal.SIGKILL)
        code = process.wait(120)
        return out, code, process.output()


def test_a_companion_killed_from_outside_does_not_end_the_run(tmp_path: Path) -> None:
    data = scenario_dict("case1", duration_s=14.0)
    out, code, output = _kill_companion_2(tmp_path, data, "never")
    assert code == 1, output
    line = next(s for s in output.splitlines() if s.startswith("failed:"))
    assert re.search(r"companion-2 died \(signal SIGKILL\) at t = \d+\.\d\d s", line), line
    m = by_sysid(json_of(out / "metrics.json"))
    assert json_of(out / "counters.json")["steps"] == 1400  # flew its whole duration
    for sysid in (1, 3, 4):
        assert m[sysid]["final_error_m"] < 0.5, m[sysid]
    assert m[2]["time_in_failsafe_s"] > 5.0


def test_a_killed_companion_is_restarted_on_failure_and_rejoins(tmp_path: Path) -> None:
    data = scenario_dict("case1", duration_s=16.0, supervision={"restart": "on_failure"})
    out, code, output = _kill_companion_2(tmp_path, data, "on_failure")
    assert code == 0, output
    note = next(s for s in output.splitlines() if "companion-2 died" in s)
    died = float(re.search(r"at t = (\d+\.\d+) s", note).group(1))  # type: ignore[union-attr]
    assert "restarted at t =" in note
    scenario = load_scenario(out / "scenario.yaml")
    errors = position_errors(scenario, read_truth(out / "truth.csv"))
    back = recovery_s(errors[2], died, 1.0)
    assert back is not None and back <= 10.0, back


def test_a_plant_crash_still_ends_the_run_with_its_records(tmp_path: Path) -> None:
    path = write_scenario(tmp_path, scenario_dict("case1", duration_s=60.0), "crash.yaml")
    out = tmp_path / "crash"
    args = [*FORMATION, "run", str(path), "--out", str(out), "--no-plots"]
    with started(args, tmp_path, "crash") as p:
        tlog = out / "telemetry.tlog"
        wait_until(lambda: tlog.exists() and tlog.stat().st_size > 100_000, 60, "flying")
        plant = wait_until(lambda: process_pid(b"plant", out / "scenario.yaml"), 10, "plant")
        os.kill(plant, signal.SIGKILL)
        code = p.wait(60)
        output = p.output()
    assert code == 1, output
    assert "failed: the plant exited with -9" in output
    truth = read_truth(out / "truth.csv")  # what reached the disk, a cut last row dropped
    assert truth.steps > 10
    for sysid in (1, 2, 3, 4):  # stopped in order, each companion wrote its record
        assert json_of(out / f"companion-{sysid}.json")["setpoints_sent"] > 10
