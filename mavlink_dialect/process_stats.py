"""What a process of the formation says about itself: its age and peak memory.

Shared by the plant's and the companion's runners (the processes' stats files), so
it lives beside the other pieces both sides use. Linux's /proc; None elsewhere.

Peak memory is ``VmHWM`` from /proc/self/status: the high-water mark of this process's
own address space. ``getrusage(RUSAGE_SELF).ru_maxrss`` is not: Linux carries it
across ``execve`` from the address space the process had before, so a process that
``subprocess`` starts from a 100 MB parent reports at least 100 MB whatever it uses
(measured: 413 MB reported by a 13 MB child of a 400 MB parent).
"""

from __future__ import annotations

import os
import resource
import sys


def process_age_s() -> float | None:
    """Seconds since this process started (Linux: /proc/self/stat's start time against
    /proc/uptime, 10 ms resolution); None where the platform does not tell."""
    try:
        with open("/proc/self/stat") as stat, open("/proc/uptime") as uptime:
            fields = stat.read().rsplit(")", 1)[1].split()
            started_ticks = int(fields[19])  # field 22, starttime, counted from field 3
            up_s = float(uptime.read().split()[0])
        return max(0.0, up_s - started_ticks / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return None


def peak_resident_kb() -> int:
    """This process's peak resident memory in KiB: VmHWM on Linux; elsewhere
    ``ru_maxrss`` (KiB on Linux and the BSDs, bytes on macOS)."""
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    peak = int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    return peak // 1024 if sys.platform == "darwin" else peak
