"""What needs the ``analysis`` extra (``pip install 'formation-sitl[analysis]'``):
plots (matplotlib) and ``formation latency-budget`` (matplotlib, cvxpy with Clarabel).

The plant and the companions need neither: a companion computer, or the docker image
that flies a formation, installs the project without them (~350 MB less).
"""

from __future__ import annotations

import importlib.util

from formation.config_loading import ConfigError

EXTRA = "pip install 'formation-sitl[analysis]'"


def available(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def require(feature: str, *modules: str) -> None:
    """A one-line error when ``feature`` cannot run here."""
    missing = [m for m in modules if not available(m)]
    if missing:
        raise ConfigError(f"{feature} needs {', '.join(missing)}, not installed here: {EXTRA}")
