"""A clean copy of what the project's wheel is built from: setuptools reuses a
``build/`` folder it finds in the tree (a module removed or a package no longer listed
would still reach a wheel built in place)."""

from __future__ import annotations

import shutil
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("mavlink_dialect", "companion", "sitl_plant", "formation")


def clean_copy(destination: Path) -> Path:
    """pyproject.toml, README.md and the packages (no caches) under ``destination``."""
    destination.mkdir(parents=True, exist_ok=True)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, destination / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for package in PACKAGES:
        shutil.copytree(REPO / package, destination / package, ignore=ignore)
    return destination
