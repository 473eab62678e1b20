"""The paper's figures for a run: every file written, a real PNG, with something drawn."""

from __future__ import annotations

import json
import math
import struct
import time
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
import pytest
from matplotlib import colors, image

from formation import metrics, plots, run_records
from formation.config_loading import validate
from formation.inmemory import InMemoryFormation
from formation.scenario import Scenario
from sitl_plant.core import TRUTH_COLUMNS
from sitl_plant.records import COUNTERS_FILE, TLOG_FILE, TRUTH_FILE, format_truth_row
from tests.support.scenarios import scenario_dict

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FIGURES = [
    "trajectories_3d.png",
    "solve_time.png",
    "inputs.png",
    "virtual_inputs.png",
    "inner_loop_errors.png",
    "position_errors.png",
]


def as_yaml_loads(value: Any) -> Any:
    """Sequences as tuples, the way ``load_scenario`` hands YAML to the strict models."""
    if isinstance(value, list | tuple):
        return tuple(as_yaml_loads(v) for v in value)
    if isinstance(value, dict):
        return {k: as_yaml_loads(v) for k, v in value.items()}
    return value


def scenario_of(base: str, **changes: Any) -> Scenario:
    return validate(Scenario, as_yaml_loads(scenario_dict(base, **changes)), base)


def png_size(path: Path) -> tuple[int, int]:
    """(width, height) from the IHDR chunk, which a valid PNG has first."""
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, f"{path.name} is not a PNG"
    assert data[12:16] == b"IHDR"
    width, height = struct.unpack(">II", data[16:24])
    return int(width), int(height)


def colour_pixels(pixels: np.ndarray, colour: str) -> int:
    """Pixels of ``colour`` blended with the white background by at least 35 %
    (antialiased thin lines are never the pure colour)."""
    towards = np.array(colors.to_rgb(colour)) - 1.0
    offset = pixels - 1.0
    alpha = offset @ towards / float(towards @ towards)
    residual = np.linalg.norm(offset - alpha[..., None] * towards, axis=-1)
    return int(np.sum((alpha > 0.35) & (residual < 0.05)))


def assert_drawn(path: Path, uavs: int) -> None:
    """A valid PNG of a plausible size with the data of ``uavs`` UAVs drawn.

    A UAV's colour (C0, C1, ... by its index) must cover more pixels than its
    legend entry alone does (under 100; 150 with the 3-D start and end
    markers). C7 is grey, the colour of the grid and the axes, so it proves
    nothing and is skipped.
    """
    width, height = png_size(path)
    assert width >= 600
    assert height >= 400
    assert path.stat().st_size > 20_000
    pixels = image.imread(path)[..., :3].astype(np.float64)
    for k in range(uavs):
        if k != 7:
            count = colour_pixels(pixels, f"C{k}")
            assert count > 200, f"{path.name}: UAV index {k} is not drawn ({count} pixels)"


@pytest.fixture(scope="module")
def case1_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Scenario, Path]:
    """Case 1 shortened to 8 s, flown in memory (with a solve clock, for Fig. 5)."""
    scenario = scenario_of("case1", duration_s=8.0)
    formation = InMemoryFormation.from_scenario(scenario, solve_clock=time.perf_counter)
    formation.run()
    plant = formation.plant
    run_dir = tmp_path_factory.mktemp("case1-plots")
    (run_dir / TRUTH_FILE).write_text(
        ",".join(TRUTH_COLUMNS) + "\n" + "".join(map(format_truth_row, plant.truth_rows))
    )
    (run_dir / TLOG_FILE).write_bytes(b"".join(plant.tlog))
    (run_dir / COUNTERS_FILE).write_text(json.dumps(plant.counters_dict()))
    return scenario, run_dir


def test_all_figures_of_a_real_run_are_written_as_pngs_and_closed(
    case1_run: tuple[Scenario, Path],
) -> None:
    matplotlib.use("Agg")
    from matplotlib import pyplot

    scenario, run_dir = case1_run
    truth = run_records.read_truth(run_dir / TRUTH_FILE)
    statuses = run_records.read_statuses(run_dir / TLOG_FILE)
    assert len(statuses) == 4
    open_before = pyplot.get_fignums()
    paths = plots.make_all_plots(run_dir, scenario, truth, statuses)
    assert pyplot.get_fignums() == open_before
    assert [p.name for p in paths] == FIGURES
    for path in paths:
        assert path.parent == run_dir
        assert_drawn(path, uavs=4)


def hand_built_run(steps: int = 300) -> tuple[Scenario, metrics.Truth]:
    scenario = scenario_of("case1", duration_s=steps * 0.01)
    rows = []
    for k in range(steps):
        t = k * 0.01
        for i, v in enumerate(scenario.vehicles):
            x, y, z = (t, math.sin(0.5 * t) + 0.5 * t + 0.5, t)
            dx, dy, dz = v.offset_ned_m
            dx += 0.2 * i  # a different, constant error per UAV
            a = (5.0 * math.sin(t + i), 0.5 * i, -5.0 * math.cos(t + i))
            rows.append((t, v.sysid, x + dx, y + dy, z + dz, 1.0, 0.0, 0.0, *a, "OFFBOARD", 1))
    return scenario, run_records.truth_from_rows(rows)


def test_a_run_without_any_status_still_gets_every_figure(tmp_path: Path) -> None:
    """A run whose companions never answered: the truth figures carry the data."""
    scenario, truth = hand_built_run()
    paths = plots.make_all_plots(tmp_path, scenario, truth, {})
    assert [p.name for p in paths] == FIGURES
    for path in paths:
        png_size(path)
    assert_drawn(tmp_path / "trajectories_3d.png", uavs=4)
    assert_drawn(tmp_path / "inputs.png", uavs=4)
    assert_drawn(tmp_path / "position_errors.png", uavs=4)


def test_zero_solve_times_do_not_break_the_log_axis(
    case1_run: tuple[Scenario, Path], tmp_path: Path
) -> None:
    """A core without a solve clock reports 0 us, which has no logarithm."""
    scenario, run_dir = case1_run
    statuses = run_records.read_statuses(run_dir / TLOG_FILE)
    zeroed = {
        s: metrics.StatusSeries(
            **{**vars_of(series), "solve_time_us": np.zeros(series.samples, dtype=np.int64)}
        )
        for s, series in statuses.items()
    }
    path = plots.plot_solve_time(tmp_path, scenario, zeroed)
    assert path == tmp_path / "solve_time.png"
    png_size(path)


def vars_of(series: metrics.StatusSeries) -> dict[str, Any]:
    return {name: getattr(series, name) for name in series.__dataclass_fields__}


def test_eight_uavs_of_case3_are_plotted(tmp_path: Path) -> None:
    scenario = scenario_of("case3", duration_s=0.5)
    formation = InMemoryFormation.from_scenario(scenario)
    formation.run()
    truth = run_records.truth_from_rows(formation.plant.truth_rows)
    statuses = run_records.statuses_from_tlog(b"".join(formation.plant.tlog))
    assert len(statuses) == 8
    paths = plots.make_all_plots(tmp_path / "nested" / "run", scenario, truth, statuses)
    for path in paths:
        png_size(path)
    assert_drawn(tmp_path / "nested" / "run" / "position_errors.png", uavs=8)
