"""Formatting a run's metrics (``formation.metrics``) for the terminal.

It reads only the plain values of ``metrics.json``, so ``formation report``
can print the summary of any run directory.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def format_summary(metrics: Mapping[str, Any]) -> str:
    """A header line and one table row per UAV, for the terminal."""
    rtf = metrics.get("real_time_factor")
    header = (
        f"{metrics['scenario']}  mode={metrics['mode']}  steps={metrics['steps']}"
        f"  wall={_fmt(metrics.get('wall_s'), '.2f')} s"
        f"  real-time factor={_fmt(rtf, '.1f')}"
        f"  late/missed steps={metrics['late_or_missed_steps']}"
    )
    columns = (
        ("UAV", 4),
        ("role", 9),
        ("ref", 4),
        ("settle_s", 9),
        ("rms10_m", 9),
        ("max_m", 9),
        ("final_m", 9),
        ("sat_%", 6),
        ("solve_p99_us", 13),
    )
    lines = [header, " ".join(name.rjust(width) for name, width in columns)]
    for v in metrics["vehicles"]:
        saturated = v.get("saturated_fraction")
        settle = v.get("settling_time_s")
        cells = (
            str(v["sysid"]),
            str(v["role"]),
            "-" if v.get("reference_sysid") is None else str(v["reference_sysid"]),
            "never" if settle is None and v.get("samples") else _fmt(settle, ".2f"),
            _fmt(v.get("rms_error_last_10s_m"), ".4f"),
            _fmt(v.get("max_error_m"), ".3f"),
            _fmt(v.get("final_error_m"), ".4f"),
            _fmt(None if saturated is None else 100.0 * saturated, ".1f"),
            _fmt((v.get("solve_time_us") or {}).get("p99"), ".0f"),
        )
        lines.append(" ".join(c.rjust(w) for c, (_, w) in zip(cells, columns, strict=True)))
    lines.append(
        "formation RMS error, last 10 s: "
        f"{_fmt(metrics.get('formation_rms_error_last_10s_m'), '.4f')} m"
        f" (settle threshold {metrics['settle_threshold_m']:g} m)"
    )
    return "\n".join(lines)


def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)
