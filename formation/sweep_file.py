"""A sweep file: a scenario, its seeds, settings every run shares and the axes of the
grid, committed so that a map can be flown again by name.

    sweep:
      scenario: ../case1.yaml          # relative to this file
      seeds: "0:10"                    # as --seeds
      fixed:                           # key paths set in every run
        links.camera.jitter_s: 0.03
      axes:                            # the cartesian product, as --set (in order)
        links.camera.loss: [0.0, 0.2, 0.4]
        links.uplink.loss+links.downlink.loss: [0.0, 0.15, 0.3]

``formation sweep FILE`` flies it; ``--set`` adds axes, ``--seeds`` replaces its seeds.
A file is a sweep file when its top level is the one key ``sweep``. Reading and
validating only: no run starts here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import Field

from formation.config_loading import ConfigError, load_mapping, validate
from formation.sweep_grid import Setting, parse_seeds, parse_setting
from mavlink_dialect.config_base import Model


class SweepSection(Model):
    scenario: str
    """The scenario file, relative to the sweep file."""
    seeds: str
    """``A:B`` (seeds A..B-1) or ``N``."""
    fixed: dict[str, Any] = Field(default_factory=dict)
    """Key paths (``a.b``, ``a.b+c.d``) and the value every run takes."""
    axes: dict[str, tuple[Any, ...]] = Field(min_length=1)
    """Key paths and their values: the grid is their cartesian product."""


class SweepFileModel(Model):
    sweep: SweepSection


@dataclass(frozen=True)
class SweepFile:
    scenario_path: Path
    seeds: range
    fixed: tuple[tuple[str, Any], ...]
    settings: list[Setting]


def is_sweep_file(data: dict[str, Any]) -> bool:
    return set(data) == {"sweep"}


def load_sweep_file(path: Path) -> SweepFile:
    """The sweep of ``path`` (a ``ConfigError`` names what is wrong, with its key path)."""
    data = load_mapping(path)
    model = validate(SweepFileModel, data, str(path))
    section = model.sweep
    scenario = (path.parent / section.scenario).resolve()
    if not scenario.is_file():
        raise ConfigError(f"{path}: sweep.scenario: no file {scenario}")
    where = f"{path}: sweep.seeds"
    seeds = parse_seeds(section.seeds, where)
    fixed = []
    for key, value in section.fixed.items():
        parse_setting(f"{key}=0")  # a well-formed key path
        fixed.append((key, value))
    settings = []
    for key, values in section.axes.items():
        if not values:
            raise ConfigError(f"{path}: sweep.axes.{key}: no values")
        parse_setting(f"{key}=0")
        settings.append(Setting(key, tuple(values)))
    return SweepFile(scenario, seeds, tuple(fixed), settings)
