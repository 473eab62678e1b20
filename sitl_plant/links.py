"""The kinds of MAVLink link a simulated vehicle has."""

from __future__ import annotations

import enum


class Link(enum.Enum):
    COMPANION = "companion"
    """The vehicle's own link to its companion computer (one per vehicle)."""
    GCS = "gcs"
    """The ground-station link, shared by every vehicle."""
