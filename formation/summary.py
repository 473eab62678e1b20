"""Formatting a run's metrics (``formation.metrics``) for the terminal.

It reads only the plain values of ``metrics.json``, so ``formation report``
can print the summary of any run directory.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def format_summary(metrics: Mapping[str, Any]) -> str:
    """A header line, one table row per UAV, the formation's RMS error, and a note
    for each figure that does not mean what it seems to."""
    rtf = metrics.get("real_time_factor")
    header = (
        f"{metrics['scenario']}  mode={metrics['mode']}  steps={metrics['steps']}"
        f"  flight wall={_fmt(metrics.get('wall_s'), '.2f')} s"
        f"  real-time factor={_fmt(rtf, '.1f')}"
    )
    if metrics.get("command_wall_s") is not None:
        header += (
            f"  command wall={metrics['command_wall_s']:.2f} s"
            f" ({_fmt(metrics.get('command_real_time_factor'), '.1f')}x real time)"
        )
    header += f"  late/missed steps={metrics['late_or_missed_steps']}"
    columns = (
        ("UAV", 4),
        ("role", 9),
        ("ref", 4),
        ("settle_s", 9),
        ("init_m", 8),
        ("rms10_m", 9),
        ("max_m", 9),
        ("final_m", 9),
        ("sat_%", 6),
        ("chatter", 8),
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
            _fmt(v.get("initial_error_m"), ".3f"),
            _fmt(v.get("rms_error_last_10s_m"), ".4f"),
            _fmt(v.get("max_error_m"), ".3f"),
            _fmt(v.get("final_error_m"), ".4f"),
            _fmt(None if saturated is None else 100.0 * saturated, ".1f"),
            _fmt(v.get("input_chatter_m_s2"), ".3f"),
            _fmt((v.get("solve_time_us") or {}).get("p99"), ".0f"),
        )
        lines.append(" ".join(c.rjust(w) for c, (_, w) in zip(cells, columns, strict=True)))
    threshold = metrics["settle_threshold_m"]
    lines.append(
        "formation RMS error, last 10 s, followers pooled: "
        f"{_fmt(metrics.get('formation_rms_error_last_10s_m'), '.4f')} m"
        f" (settled: error < {threshold:g} m, strictly)"
    )
    lines.append("chatter: the applied input's RMS step-to-step change, last 10 s, m/s^2")
    for v in metrics["vehicles"]:
        if v.get("started_settled"):
            lines.append(
                f"UAV {v['sysid']}: inside the band from the first sample"
                f" (initial error {_fmt(v.get('initial_error_m'), '.3f')} m < {threshold:g} m):"
                " settle_s 0 is no convergence"
            )
        faults = _faults(v)
        if faults:
            lines.append(f"UAV {v['sysid']}: {faults}")
        if v.get("a_max_changed"):
            lines.append(
                f"UAV {v['sysid']}: input bounds changed by PARAM_SET during the run"
                f" (at the end {v.get('a_max_m_s2')} m/s^2); sat_% uses the bounds in force"
            )
    return "\n".join(lines)


def _faults(v: Mapping[str, Any]) -> str:
    """What faults did to one UAV, or "" if nothing happened to it."""
    parts = []
    for key, name in (
        ("time_in_failsafe_s", "failsafe"),
        ("time_coasting_s", "coasting"),
        ("time_lost_s", "reference lost"),
    ):
        if v.get(key):
            parts.append(f"{name} {v[key]:.2f} s")
    losses = {ch: f for ch, f in (v.get("link_loss_fraction") or {}).items() if f}
    if losses:
        parts.append("lost " + ", ".join(f"{100 * f:.1f} % {ch}" for ch, f in losses.items()))
    for e in v.get("events") or []:
        back = e.get("recovery_s")
        after = "never back" if back is None else f"back below the band {back:.2f} s after"
        parts.append(f"{e['kind'].replace('_', ' ')} at {e['t_s']:g} s: {after}")
    return "; ".join(parts)


def _fmt(value: float | None, spec: str) -> str:
    return "-" if value is None else format(value, spec)
