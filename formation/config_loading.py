"""Reading YAML configuration at the edge: one clear line per problem, never a traceback.

Every problem -- a missing or unreadable file, text that is not YAML, a
document that is not a mapping, an unknown key, a wrong type, an impossible
value -- becomes a ``ConfigError`` whose message names the file, the key
path (``vehicles[2].reference_sysid``) and the problem.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

M = TypeVar("M", bound=BaseModel)


class ConfigError(Exception):
    """A configuration problem, with a one-line message for the user."""


def load_mapping(path: Path) -> dict[str, Any]:
    """The YAML document in ``path``, which must be a mapping."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "cannot be parsed"
        raise ConfigError(f"{path}: not valid YAML{where}: {problem}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of keys at the top level")
    return {key: _tuples(value) for key, value in data.items()}


def _tuples(value: Any) -> Any:
    """YAML sequences as tuples: configuration models are frozen and strict."""
    if isinstance(value, list):
        return tuple(_tuples(v) for v in value)
    if isinstance(value, dict):
        return {k: _tuples(v) for k, v in value.items()}
    return value


def key_path(loc: tuple[int | str, ...], data: Any = None) -> str:
    """``('vehicles', 2, 'sysid')`` -> ``vehicles[2].sysid``. With the validated ``data``,
    a segment that is no key of its mapping but one of its values -- the variant pydantic
    names for a tagged union, e.g. an event's ``kind`` -- is left out: nobody wrote it."""
    out = ""
    node = data
    for part in loc:
        if isinstance(node, dict) and isinstance(part, str) and part not in node:
            if part in node.values():
                continue
            node = None
        elif isinstance(node, dict | tuple | list):
            try:
                node = node[part]  # type: ignore[index]
            except (KeyError, IndexError, TypeError):
                node = None
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


CLEARER = {"extra_forbidden": "unknown key", "missing": "missing (required)"}
"""pydantic messages that say less than they could, by error type."""


def _message(error: Any) -> str:
    if error["type"] == "union_tag_invalid":
        ctx = error.get("ctx") or {}
        return f"{ctx.get('tag')!r} is not one of {ctx.get('expected_tags')}"
    return CLEARER.get(error["type"], str(error["msg"]).removeprefix("Value error, "))


def validate(
    model: type[M], data: dict[str, Any], source: str, given: dict[str, str] | None = None
) -> M:
    """Validate ``data`` as ``model`` or raise a one-line ``ConfigError``.

    ``given`` names where top-level keys came from when not from ``source``
    (``{"duration_s": "--duration"}``), so the message blames the right place.
    """
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        message = _message(first)
        loc = tuple(first["loc"])
        where = key_path(loc, data)
        more = len(exc.errors()) - 1
        suffix = f" (and {more} more problem{'s' if more > 1 else ''})" if more else ""
        location = f"{where}: " if where else ""
        origin = (given or {}).get(str(loc[0])) if loc else None
        if origin:
            source = f"{origin} ({source})"
        raise ConfigError(f"{source}: {location}{message}{suffix}") from None
