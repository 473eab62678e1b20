"""The runs of a sweep: the cartesian product of ``--set KEY=V1,V2,...`` values times
the seeds of ``--seeds A:B``, each validated up front as a scenario.

* ``--seeds A:B`` is A, A+1, ..., B-1 (as a Python range; ``--seeds 0:3`` is three
  seeds); ``--seeds N`` is the one seed N.
* ``KEY`` is a key path into the scenario (``camera.latency_s``,
  ``controller.outer.a``, ``vehicles[1].offset_ned_m``); mappings that are missing on
  the way are made (a default section can be set). Several paths joined by ``+``
  (``links.uplink.loss+links.downlink.loss``) take the same value together. Each value
  is read as YAML (``0.05``, ``true``, ``[1, 2, 3]``: commas inside brackets belong to the value).
* Every cell is validated as ``formation run`` validates a scenario: one line naming
  the cell and the key path.

No I/O but reading the scenario file.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from formation.config_loading import ConfigError, validate
from formation.scenario import OVERRIDE_FLAGS, Scenario, load_scenario_mapping

_PART = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)")


@dataclass(frozen=True)
class Setting:
    key: str
    values: tuple[Any, ...]


@dataclass(frozen=True)
class SweepRun:
    run_id: str
    """Stable across invocations: the cell's settings and the seed (a resumed sweep
    knows its finished runs by it)."""
    cell: tuple[tuple[str, Any], ...]
    seed: int
    data: dict[str, Any]
    """The scenario mapping of this run (settings and seed applied)."""

    @property
    def cell_label(self) -> str:
        return ", ".join(f"{k}={_text(v)}" for k, v in self.cell) or "(scenario)"


def parse_seeds(text: str, flag: str = "--seeds") -> range:
    try:
        if ":" in text:
            low, high = (int(p) for p in text.split(":", 1))
        else:
            low = int(text)
            high = low + 1
    except ValueError:
        raise ConfigError(f"{flag} {text}: expected A:B (seeds A..B-1) or N") from None
    if low < 0 or high <= low:
        raise ConfigError(f"{flag} {text}: expected 0 <= A < B")
    return range(low, high)


def parse_setting(text: str) -> Setting:
    key, sep, values = text.partition("=")
    key = key.strip()
    if not sep or not key or not values.strip():
        raise ConfigError(f"--set {text}: expected KEY=V1,V2,...")
    for part in key.split("+"):
        _path(part, text)  # well-formed key paths
    if key == "seed":
        raise ConfigError(f"--set {text}: the seeds are --seeds A:B")
    parsed = []
    for value in _split(values):
        try:
            number = _number(value)
            parsed.append(number if number is not None else yaml.safe_load(value))
        except yaml.YAMLError:
            raise ConfigError(f"--set {text}: {value!r} is not a YAML value") from None
    seen = [json.dumps(float(v) if _is_number(v) else v, sort_keys=True) for v in parsed]
    if len(set(seen)) != len(seen):
        raise ConfigError(f"--set {text}: a value is given twice")
    return Setting(key, tuple(parsed))


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _number(text: str) -> int | float | None:
    """``5e-2`` is a number too (YAML 1.1 would read it as text)."""
    for kind in (int, float):
        try:
            return kind(text.strip())
        except ValueError:
            continue
    return None


def _split(text: str) -> list[str]:
    """Values split at the commas outside brackets (``[1, 1, 1],[2, 2, 2]`` is two)."""
    parts, depth, current = [], 0, ""
    for char in text:
        depth += {"[": 1, "{": 1, "]": -1, "}": -1}.get(char, 0)
        if char == "," and depth == 0:
            parts.append(current)
            current = ""
        else:
            current += char
    return [*parts, current]


def _path(key: str, where: str) -> list[str | int]:
    parts: list[str | int] = []
    for piece in key.split("."):
        match = _PART.fullmatch(piece)
        if match is None:
            raise ConfigError(f"--set {where}: {key!r} is not a key path (a.b[1].c)")
        parts.append(match.group(1))
        parts += [int(i) for i in re.findall(r"\[(\d+)\]", match.group(2))]
    return parts


def apply(data: dict[str, Any], key: str, value: Any) -> dict[str, Any]:
    """A copy of ``data`` with ``key`` set to ``value``."""
    out = copy.deepcopy(data)
    parts = _path(key, key)
    node: Any = out
    for here, nxt in itertools.pairwise(parts):
        if isinstance(here, int):
            if not isinstance(node, list) or here >= len(node):
                raise ConfigError(f"--set {key}: index {here} is beyond the list")
        elif not isinstance(node, dict):
            raise ConfigError(f"--set {key}: {here!r} is not in a mapping")
        elif node.get(here) is None:
            node[here] = [] if isinstance(nxt, int) else {}
        if isinstance(node[here], tuple):  # a scenario file's lists are read as tuples
            node[here] = list(node[here])
        node = node[here]
    last = parts[-1]
    if isinstance(last, int):
        if not isinstance(node, list) or last >= len(node):
            raise ConfigError(f"--set {key}: index {last} is beyond the list")
    elif not isinstance(node, dict):
        raise ConfigError(f"--set {key}: {last!r} is not in a mapping")
    node[last] = value
    return out


def apply_setting(data: dict[str, Any], key: str, value: Any) -> dict[str, Any]:
    """A copy of ``data`` with every path of ``key`` (``a.b+c.d``) set to ``value``."""
    for part in key.split("+"):
        data = apply(data, part, value)
    return data


def _text(value: Any) -> str:
    return json.dumps(value, sort_keys=True) if not isinstance(value, str) else value


def run_id(cell: tuple[tuple[str, Any], ...], seed: int) -> str:
    text = json.dumps([[k, v] for k, v in sorted(cell)] + [["seed", seed]], sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def sweep_runs(
    scenario_path: Path,
    settings: list[Setting],
    seeds: range,
    overrides: dict[str, Any] | None = None,
    fixed: tuple[tuple[str, Any], ...] = (),
) -> list[SweepRun]:
    """Every run of the sweep, each cell validated (a ``ConfigError`` names the first
    that is not a valid scenario); ``fixed``: key paths set in every run (a sweep file's)."""
    base = load_scenario_mapping(scenario_path)
    base.update(overrides or {})
    for key, value in fixed:
        base = apply_setting(base, key, value)
    keys = [s.key for s in settings]
    if len(set(keys)) != len(keys):
        raise ConfigError("--set: a key is given twice")
    runs = []
    for combination in itertools.product(*(s.values for s in settings)):
        cell = tuple(zip(keys, combination, strict=True))
        data = base
        for key, value in cell:
            data = apply_setting(data, key, value)
        label = ", ".join(f"{k}={_text(v)}" for k, v in cell)
        where = f"{scenario_path} with {label}" if label else str(scenario_path)
        given = {key: OVERRIDE_FLAGS.get(key, key) for key in overrides or {}}
        validate(Scenario, data, where, given)
        for seed in seeds:
            seeded = {**data, "seed": seed}
            runs.append(SweepRun(run_id(cell, seed), cell, seed, seeded))
    return runs
