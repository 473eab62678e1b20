"""One run of a sweep, as a Dask worker flies it: the scenario mapping in, one row of
the results table out. A run that raises is a row with its error, never an exception
(the sweep goes on).

``inmemory`` (the default) flies the plant core and every companion core in one
process: the truth and metrics of a networked lockstep run, byte for byte, without
sockets. ``processes`` runs ``formation run`` (lockstep) into the sweep's ``runs/``
folder, with a free block of ports of its own.
"""

from __future__ import annotations

import random
import socket
import time
import traceback
from pathlib import Path
from typing import Any, Literal

import yaml

Mode = Literal["inmemory", "processes"]

METRIC_COLUMNS = (
    "success",
    "formation_rms_m",
    "worst_rms_m",
    "max_settle_s",
    "max_final_error_m",
    "max_error_m",
    "max_saturation_pct",
    "max_chatter_m_s2",
)
"""What each row gives of a run's metrics (followers; None where undefined)."""


def summarise(metrics: dict[str, Any]) -> dict[str, Any]:
    """The row's metric columns from a run's ``metrics.json`` content."""
    vehicles = metrics["vehicles"]
    followers = [v for v in vehicles if v["role"] == "follower"] or vehicles

    def worst(key: str) -> float | None:
        values = [v[key] for v in followers if v.get(key) is not None]
        return max(values) if values else None

    settles = [v["settling_time_s"] for v in vehicles]
    saturation = worst("saturated_fraction")
    return {
        # every UAV settles (below the threshold and stays there to the end)
        "success": all(s is not None for s in settles),
        "formation_rms_m": metrics.get("formation_rms_error_last_10s_m"),
        "worst_rms_m": worst("rms_error_last_10s_m"),
        "max_settle_s": None if None in settles else max(settles),
        "max_final_error_m": worst("final_error_m"),
        "max_error_m": worst("max_error_m"),
        "max_saturation_pct": None if saturation is None else 100.0 * saturation,
        "max_chatter_m_s2": worst("input_chatter_m_s2"),
    }


def fly_in_memory(data: dict[str, Any]) -> dict[str, Any]:
    """The metrics of the scenario flown in memory (what ``formation run --lockstep``
    computes from its files)."""
    from formation.inmemory import InMemoryFormation
    from formation.metrics import compute_metrics
    from formation.run_records import statuses_from_tlog, truth_from_rows
    from formation.scenario import Scenario

    scenario = Scenario.model_validate(data)
    formation = InMemoryFormation.from_scenario(scenario)
    formation.run()
    truth = truth_from_rows(formation.plant.truth_rows)
    statuses = statuses_from_tlog(b"".join(formation.plant.tlog))
    counters = formation.plant.counters_dict()
    return compute_metrics(scenario, truth, statuses, counters, {}, mode="lockstep")


def _free_ports(count: int) -> int:
    """The first of ``count`` consecutive ports free for UDP and TCP right now, below
    the kernel's usual ephemeral range (32768)."""
    rng = random.Random()
    for _ in range(200):
        base = rng.randrange(20000, 32000 - count)
        socks: list[socket.socket] = []
        try:
            for port in range(base, base + count):
                for kind in (socket.SOCK_DGRAM, socket.SOCK_STREAM):
                    sock = socket.socket(socket.AF_INET, kind)
                    socks.append(sock)
                    sock.bind(("127.0.0.1", port))
        except OSError:
            continue
        finally:
            for sock in socks:
                sock.close()
        return base
    raise RuntimeError(f"no {count} consecutive free ports")


def fly_processes(data: dict[str, Any], run_dir: Path) -> dict[str, Any]:
    """``formation run --lockstep`` as a process of its own (a Dask task runs in a
    worker's thread, where ``formation run`` could not take its signals)."""
    import json
    import subprocess
    import sys

    count = len(data["vehicles"])
    base = _free_ports(3 * count)
    network = dict(data.get("network") or {})
    network.update(
        link_base_port=base,
        camera_base_port=base + count,
        tcp_base_port=base + 2 * count,
        tcp_port_step=1,
    )
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / "sweep-scenario.yaml"
    path.write_text(yaml.safe_dump({**data, "network": network}, sort_keys=False))
    args = [sys.executable, "-m", "formation.cli", "run", str(path), "--lockstep"]
    args += ["--no-plots", "--out", str(run_dir)]
    done = subprocess.run(args, capture_output=True, text=True, timeout=3600, check=False)
    if done.returncode != 0:
        said = (done.stdout + done.stderr).strip().splitlines()
        raise RuntimeError(f"formation run exited {done.returncode}: {said[-1] if said else ''}")
    metrics: dict[str, Any] = json.loads((run_dir / "metrics.json").read_text())
    return metrics


def run_one(run: dict[str, Any]) -> dict[str, Any]:
    """One row: ``run`` holds ``run_id``, ``cell`` (key, value pairs), ``seed``,
    ``data``, ``mode`` and (processes) ``runs_dir``."""
    started = time.perf_counter()
    row: dict[str, Any] = {"run_id": run["run_id"], "seed": run["seed"], "mode": run["mode"]}
    row.update({f"set:{key}": value for key, value in run["cell"]})
    try:
        if run["mode"] == "processes":
            metrics = fly_processes(run["data"], Path(run["runs_dir"]).resolve() / run["run_id"])
        else:
            metrics = fly_in_memory(run["data"])
        row.update(summarise(metrics), status="ok", error="")
    except Exception as exc:  # a failed run is a row, never the end of the sweep
        last = traceback.format_exception_only(type(exc), exc)[-1].strip()
        row.update(dict.fromkeys(METRIC_COLUMNS), status="error", error=last)
    row["wall_s"] = round(time.perf_counter() - started, 3)
    return row
