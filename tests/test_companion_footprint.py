"""What a companion process loads: it runs on small computers (issue 11).

Checked without timing anything (machines here pause at random): the modules a
companion imports -- no scipy, no filterpy, no simulator -- and its resident memory
once imported, with a generous bound. Import time and memory are measured by
``formation bench``; here a fresh interpreter imports what ``formation companion``
runs and reports ``sys.modules`` and VmRSS.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

PROBE = """
import json, sys
import companion.runner, companion.core, companion.outputs.ardupilot, companion.outputs.px4
from companion.config import CompanionConfig
from companion.core import CompanionCore
config = CompanionConfig.model_validate(
    {"sysid": 2, "role": "follower", "reference_sysid": 1, "lockstep": True}
)
CompanionCore(config)
rss_kb = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmRSS"))
print(json.dumps({"modules": sorted(sys.modules), "rss_kb": rss_kb}))
"""

RSS_BOUND_MB = 90.0
"""Generous: about 45 MB measured with the project's bytecode compiled (``make``
compiles it; without it the generated dialect alone is compiled again by every process,
~80 MB that stay resident)."""


def probe() -> dict[str, object]:
    result = subprocess.run(
        [sys.executable, "-c", PROBE], capture_output=True, text=True, check=True, timeout=120
    )
    data: dict[str, object] = json.loads(result.stdout)
    return data


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/status")
def test_a_companion_loads_no_scipy_filterpy_or_simulator_and_stays_small() -> None:
    data = probe()
    modules = data["modules"]
    assert isinstance(modules, list)
    heavy = [m for m in modules if m.split(".")[0] in ("scipy", "filterpy", "matplotlib")]
    assert heavy == []
    assert not [m for m in modules if m.split(".")[0] in ("sitl_plant", "formation")]
    rss_kb = data["rss_kb"]
    assert isinstance(rss_kb, int)
    assert rss_kb / 1024 < RSS_BOUND_MB
