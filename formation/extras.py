"""What needs an extra: ``analysis`` (``pip install 'formation-sitl[analysis]'``) for
plots (matplotlib) and ``formation latency-budget`` (matplotlib, cvxpy with Clarabel);
``sweep`` for ``formation sweep`` and ``tune`` (Dask distributed, pyarrow, tqdm, Optuna).

The plant and the companions need neither: a companion computer, or the docker image
that flies a formation, installs the project without them (~350 MB less).
"""

from __future__ import annotations

import importlib.util

from formation.config_loading import ConfigError

EXTRA = "pip install 'formation-sitl[analysis]'"
EXTRAS = {"distributed": "sweep", "pyarrow": "sweep", "tqdm": "sweep", "optuna": "sweep"}
"""The extra of each optional module that is not in ``analysis``."""


def available(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def require(feature: str, *modules: str) -> None:
    """A one-line error when ``feature`` cannot run here."""
    missing = [m for m in modules if not available(m)]
    if missing:
        extra = EXTRAS.get(missing[0], "analysis")
        raise ConfigError(
            f"{feature} needs {', '.join(missing)}, not installed here: "
            f"pip install 'formation-sitl[{extra}]'"
        )
