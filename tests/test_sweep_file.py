"""Sweep files (configs/sweeps/), key paths that move together, and the robustness maps."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from formation.config_loading import ConfigError
from formation.sweep_file import load_sweep_file
from formation.sweep_grid import parse_setting, sweep_runs
from formation.sweep_report import cell_statistics, maps
from tests.support.scenarios import CONFIGS

SWEEPS = CONFIGS / "sweeps"


@pytest.mark.parametrize("case", ["case1", "case3"])
def test_the_committed_robustness_sweeps_cross_the_conditions(case: str) -> None:
    spec = load_sweep_file(SWEEPS / f"robustness-{case}.yaml")
    assert spec.scenario_path == (CONFIGS / f"{case}.yaml").resolve()
    assert spec.seeds == range(10)
    axes = {s.key: s.values for s in spec.settings}
    assert max(axes["links.camera.loss"]) == 0.4 and min(axes["links.camera.loss"]) == 0.0
    assert None in axes["links.camera.burst"] and len(axes["links.camera.burst"]) == 2
    assert max(axes["links.camera.delay_s"]) == 0.1
    assert max(axes["links.uplink.loss+links.downlink.loss"]) == 0.3
    runs = sweep_runs(spec.scenario_path, spec.settings, range(1), fixed=spec.fixed)
    assert len(runs) == 3 * 2 * 3 * 3
    worst = max(runs, key=lambda r: [v for _, v in r.cell if isinstance(v, float)])
    links = worst.data["links"]
    # fixed settings reach every run; a + key sets both links alike
    assert links["camera"]["jitter_s"] == 0.03
    assert links["uplink"]["delay_s"] == links["downlink"]["delay_s"] == 0.04
    assert links["uplink"]["loss"] == links["downlink"]["loss"]


def test_a_plus_key_takes_one_value_on_every_path() -> None:
    setting = parse_setting("links.uplink.loss+links.downlink.loss=0.1,0.2")
    runs = sweep_runs(CONFIGS / "case1.yaml", [setting], range(1))
    assert [
        (r.data["links"]["uplink"]["loss"], r.data["links"]["downlink"]["loss"]) for r in runs
    ] == [
        (0.1, 0.1),
        (0.2, 0.2),
    ]
    with pytest.raises(ConfigError, match="not a key path"):
        parse_setting("links.uplink.loss+=0.1")


def test_a_malformed_sweep_file_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("sweep:\n  scenario: nowhere.yaml\n  seeds: '0:2'\n  axes: {seed: [1]}\n")
    with pytest.raises(ConfigError, match="no file"):
        load_sweep_file(bad)
    (tmp_path / "s.yaml").write_text((CONFIGS / "case1.yaml").read_text())
    bad.write_text("sweep:\n  scenario: s.yaml\n  seeds: '0:2'\n  axes: {seed: [1]}\n")
    with pytest.raises(ConfigError, match="--seeds"):
        load_sweep_file(bad)
    bad.write_text("sweep:\n  scenario: s.yaml\n  seeds: '0:2'\n  axis: {dt_s: [0.01]}\n")
    with pytest.raises(ConfigError, match=r"sweep\.axes: missing"):
        load_sweep_file(bad)
    result = subprocess.run(
        [sys.executable, "-m", "formation.cli", "sweep", str(bad)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert result.returncode == 2
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr


def test_the_maps_place_each_cell_by_its_keys(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    rows = []
    for loss in (0.0, 0.2):
        for link in (0.0, 0.3):
            for burst in (None, {"p_enter": 0.005, "p_exit": 0.05}):
                for seed in range(3):
                    worst = 0.1 + loss + link + (0.5 if burst else 0.0) + 0.01 * seed
                    rows.append(
                        {
                            "set:links.camera.loss": loss,
                            "set:links.uplink.loss+links.downlink.loss": link,
                            "set:links.camera.burst": None if burst is None else json.dumps(burst),
                            "status": "ok",
                            "success": seed < 2,
                            "formation_rms_m": worst / 2,
                            "worst_rms_m": worst,
                            "max_settle_s": 2.0 + seed,
                            "max_saturation_pct": 1.0,
                        }
                    )
    cells = cell_statistics(rows)
    order = ["links.camera.loss", "links.uplink.loss+links.downlink.loss", "links.camera.burst"]
    made = maps(tmp_path, cells, order)
    assert [p.name for p in made] == ["map_worst_rms.png", "map_settle.png"]
    assert all(p.stat().st_size > 10_000 for p in made)
    one = next(
        c
        for c in cells
        if c["cell"]["links.camera.loss"] == 0.2 and c["cell"]["links.camera.burst"] is not None
    )
    assert one["success_rate"] == pytest.approx(2 / 3)
    assert one["worst_rms_m"]["p90"] == pytest.approx(
        0.1 + 0.2 + 0.5 + 0.018 + one["cell"][order[1]]
    )
