"""The paper's Figures 4-9 for one run, as PNG files in its run directory.

One function per figure; each takes the arrays ``formation.run_records`` reads
and returns the path it wrote. Figures are built on matplotlib's ``Figure``
with an Agg canvas, never through pyplot: no global figure registry to leak
into and no process-wide backend to switch, so plotting works headless and
inside any caller.

Colours follow the vehicle's index in the scenario, the same in every figure;
legends name UAVs by sysid ("UAV 3").
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from companion.core import desired_path
from formation.metrics import position_errors
from formation.run_records import FloatArray, StatusSeries, Truth
from formation.scenario import Scenario, companion_config

TRAJECTORIES_FILE = "trajectories_3d.png"
SOLVE_TIME_FILE = "solve_time.png"
INPUTS_FILE = "inputs.png"
VIRTUAL_INPUTS_FILE = "virtual_inputs.png"
INNER_LOOP_ERRORS_FILE = "inner_loop_errors.png"
POSITION_ERRORS_FILE = "position_errors.png"

DPI = 110
_WIDE = (10.0, 5.5)
_TALL = (10.0, 8.0)


def _new_figure(size: tuple[float, float]) -> Figure:
    figure = Figure(figsize=size, dpi=DPI, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def _save(figure: Figure, path: Path) -> Path:
    figure.savefig(path, dpi=DPI)
    figure.clear()
    return path


def _label(sysid: int) -> str:
    return f"UAV {sysid}"


def _style(scenario: Scenario, sysid: int, labelled: bool = True) -> dict[str, Any]:
    """Colour, legend label and drawing order (the first vehicles, the leader, on top)."""
    index = scenario.index_of(sysid)
    style: dict[str, Any] = {
        "color": f"C{index % 10}",
        "zorder": 2.0 + (len(scenario.vehicles) - index) / len(scenario.vehicles),
    }
    if labelled:
        style["label"] = _label(sysid)
    return style


def _title_and_legend(figure: Figure, title: str, entries: int) -> None:
    """Title above the axes, legend below them, where it hides no data."""
    figure.suptitle(title)
    if entries == 0:
        return
    figure.legend(
        loc="outside lower center", ncols=max(1, min(entries, 9)), fontsize="small", frameon=False
    )


def _ordered(scenario: Scenario, sysids: Iterable[int]) -> list[int]:
    """``sysids`` in the scenario's vehicle order."""
    present = set(sysids)
    return [v.sysid for v in scenario.vehicles if v.sysid in present]


def plot_trajectories_3d(run_dir: Path, scenario: Scenario, truth: Truth) -> Path:
    """Fig. 4: every UAV's true 3-D track (o start, ^ end) and the leader's desired path.

    Axes east, north, altitude (= -z): a right-handed frame that reads like a map.
    """
    figure = _new_figure((9.0, 7.5))
    ax = figure.add_subplot(projection="3d")
    order = _ordered(scenario, truth.vehicles)
    longest = max((truth.vehicles[s].t_s for s in order), key=len, default=None)
    leader = next((v for v in scenario.vehicles if v.role == "leader"), None)
    entries = len(order)
    if leader is not None and longest is not None and len(longest):
        path = desired_path(companion_config(scenario, leader.sysid, lockstep=True))
        assert path is not None  # a leader always has a path
        p = np.array([path.position_ned_m(t) for t in longest.tolist()])
        ax.plot(p[:, 1], p[:, 0], -p[:, 2], "k--", linewidth=1.2, label="desired path", zorder=4)
        entries += 1
    for sysid in order:
        pos = truth.vehicles[sysid].pos_ned_m
        if not len(pos):
            continue
        style = _style(scenario, sysid)
        ax.plot(pos[:, 1], pos[:, 0], -pos[:, 2], linewidth=1.4, **style)
        marker_style = _style(scenario, sysid, labelled=False)
        ax.scatter(pos[0, 1], pos[0, 0], -pos[0, 2], marker="o", s=18, **marker_style)
        ax.scatter(pos[-1, 1], pos[-1, 0], -pos[-1, 2], marker="^", s=30, **marker_style)
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_zlabel("altitude (m)")
    _title_and_legend(figure, f"{scenario.name}: UAV trajectories (o start, ^ end)", entries)
    return _save(figure, run_dir / TRAJECTORIES_FILE)


def plot_solve_time(
    run_dir: Path, scenario: Scenario, statuses: Mapping[int, StatusSeries]
) -> Path:
    """Fig. 5: each companion's solve time per control step (FORMATION_STATUS), log scale,
    with the sampling interval for comparison."""
    figure = _new_figure(_WIDE)
    ax = figure.add_subplot()
    order = _ordered(scenario, statuses)
    positive = False
    for sysid in order:
        s = statuses[sysid]
        solve = s.solve_time_us.astype(np.float64)
        # A zero solve time (a core without a solve clock) has no logarithm.
        solve[solve <= 0] = np.nan
        positive = positive or bool(np.any(np.isfinite(solve)))
        ax.plot(s.t_s, solve, linewidth=0.8, **_style(scenario, sysid))
    ax.axhline(scenario.dt_s * 1e6, color="k", linestyle="--", linewidth=1.0, label="sampling step")
    if positive:
        ax.set_yscale("log")
    else:
        ax.text(0.5, 0.5, "no solve times recorded", transform=ax.transAxes, ha="center")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("solve time (us)")
    ax.grid(True, which="both", alpha=0.3)
    _title_and_legend(figure, f"{scenario.name}: controller solve time per UAV", len(order) + 1)
    return _save(figure, run_dir / SOLVE_TIME_FILE)


def _three_axes(
    run_dir: Path,
    scenario: Scenario,
    filename: str,
    title: str,
    ylabels: Sequence[str],
    series: Mapping[int, tuple[FloatArray, FloatArray]],
    bounds: Callable[[int], Sequence[float]] | None = None,
) -> Path:
    """Three stacked time plots, one per column of each UAV's (n, 3) values."""
    figure = _new_figure(_TALL)
    axes = figure.subplots(3, 1, sharex=True)
    order = _ordered(scenario, series)
    for sysid in order:
        t_s, values = series[sysid]
        for k, ax in enumerate(axes):
            ax.plot(t_s, values[:, k], linewidth=0.9, **_style(scenario, sysid, labelled=k == 0))
    if not order:
        axes[0].text(0.5, 0.5, "nothing recorded", transform=axes[0].transAxes, ha="center")
    for k, ax in enumerate(axes):
        if bounds is not None:
            for b in sorted({float(bounds(sysid)[k]) for sysid in order}):
                ax.axhline(b, color="k", linestyle=":", linewidth=0.8)
                ax.axhline(-b, color="k", linestyle=":", linewidth=0.8)
        ax.set_ylabel(ylabels[k])
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    _title_and_legend(figure, title, len(order))
    return _save(figure, run_dir / filename)


def plot_inputs(run_dir: Path, scenario: Scenario, truth: Truth) -> Path:
    """Fig. 6: the inputs the plant applied (truth), per axis, with the Eq. (2) bounds."""
    return _three_axes(
        run_dir,
        scenario,
        INPUTS_FILE,
        f"{scenario.name}: applied inputs (dotted: bounds)",
        (
            "a_x along velocity (m/s²)",
            "a_y pitch, + down (m/s²)",
            "a_z turn, + right (m/s²)",
        ),
        {s: (v.t_s, v.accel_m_s2) for s, v in truth.vehicles.items()},
        lambda sysid: scenario.limits(scenario.index_of(sysid)).a_max_m_s2,
    )


def plot_virtual_inputs(
    run_dir: Path, scenario: Scenario, statuses: Mapping[int, StatusSeries]
) -> Path:
    """Fig. 7: the outer loop's virtual input u (Eq. 33), NED, from FORMATION_STATUS."""
    return _three_axes(
        run_dir,
        scenario,
        VIRTUAL_INPUTS_FILE,
        f"{scenario.name}: virtual input u of the outer loop",
        ("u north (m/s)", "u east (m/s)", "u down (m/s)"),
        {s: (v.t_s, v.u_ned_m_s) for s, v in statuses.items()},
    )


def plot_inner_loop_errors(
    run_dir: Path, scenario: Scenario, statuses: Mapping[int, StatusSeries]
) -> Path:
    """Fig. 8: the sliding surfaces s_v, s_chi, s_gamma (Eq. 35), from FORMATION_STATUS."""
    return _three_axes(
        run_dir,
        scenario,
        INNER_LOOP_ERRORS_FILE,
        f"{scenario.name}: inner-loop errors, sliding surfaces s = state - reference (Eq. 35)",
        ("s_v (m/s)", "s_chi (rad)", "s_gamma (rad)"),
        {
            s: (v.t_s, np.column_stack((v.s_v_m_s, v.s_chi_rad, v.s_gamma_rad)))
            for s, v in statuses.items()
        },
    )


def plot_position_errors(run_dir: Path, scenario: Scenario, truth: Truth) -> Path:
    """Fig. 9: each UAV's formation error (``formation.metrics``) and the settle threshold."""
    figure = _new_figure(_WIDE)
    ax = figure.add_subplot()
    errors = position_errors(scenario, truth)
    order = _ordered(scenario, (s for s, e in errors.items() if len(e.t_s)))
    for sysid in order:
        e = errors[sysid]
        ax.plot(e.t_s, e.error_m, linewidth=1.0, **_style(scenario, sysid))
    threshold = scenario.metrics.settle_threshold_m
    ax.axhline(
        threshold,
        color="k",
        linestyle="--",
        linewidth=1.0,
        label=f"settle threshold {threshold:g} m",
    )
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position error (m)")
    ax.grid(True, alpha=0.3)
    _title_and_legend(
        figure,
        f"{scenario.name}: position error (leader: from desired path; followers: from formation)",
        len(order) + 1,
    )
    return _save(figure, run_dir / POSITION_ERRORS_FILE)


def make_all_plots(
    run_dir: Path, scenario: Scenario, truth: Truth, statuses: Mapping[int, StatusSeries]
) -> list[Path]:
    """Figures 4-9 in ``run_dir``, in the paper's order."""
    run_dir.mkdir(parents=True, exist_ok=True)
    return [
        plot_trajectories_3d(run_dir, scenario, truth),
        plot_solve_time(run_dir, scenario, statuses),
        plot_inputs(run_dir, scenario, truth),
        plot_virtual_inputs(run_dir, scenario, statuses),
        plot_inner_loop_errors(run_dir, scenario, statuses),
        plot_position_errors(run_dir, scenario, truth),
    ]
