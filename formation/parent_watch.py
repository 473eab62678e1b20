"""Stop a child process when the process that started it is gone.

``formation run`` passes ``--parent-pid``; the plant and companion runners
check it about once a second. A process whose parent died is re-parented,
so ``os.getppid()`` no longer matches.
"""

from __future__ import annotations

import os


class ParentWatch:
    def __init__(self, parent_pid: int | None, period_s: float = 1.0) -> None:
        self.parent_pid = parent_pid
        self.period_s = period_s
        self._next_check_s = 0.0

    def orphaned(self, now_s: float) -> bool:
        """Whether the parent is gone (checked at most once per period)."""
        if self.parent_pid is None or now_s < self._next_check_s:
            return False
        self._next_check_s = now_s + self.period_s
        return os.getppid() != self.parent_pid
