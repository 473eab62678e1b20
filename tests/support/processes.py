"""Processes the tests start: always stopped, their output kept for failure messages."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

FORMATION = [sys.executable, "-m", "formation.cli"]


class Process:
    def __init__(self, args: list[str], log_dir: Path, name: str) -> None:
        self.name = name
        self.stdout_path = log_dir / f"{name}.stdout"
        self.stderr_path = log_dir / f"{name}.stderr"
        self._stdout = open(self.stdout_path, "w")  # noqa: SIM115
        self._stderr = open(self.stderr_path, "w")  # noqa: SIM115
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.popen = subprocess.Popen(
            args, stdout=self._stdout, stderr=self._stderr, env=env, start_new_session=True
        )

    def output(self) -> str:
        for stream in (self._stdout, self._stderr):
            if not stream.closed:
                stream.flush()
        return self.stdout_path.read_text() + self.stderr_path.read_text()

    def wait(self, timeout_s: float) -> int:
        try:
            return self.popen.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise AssertionError(
                f"{self.name} did not exit within {timeout_s} s:\n{self.output()}"
            ) from None

    def signal(self, signum: int) -> None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.popen.pid, signum)

    def stop(self, timeout_s: float = 10.0) -> int | None:
        if self.popen.poll() is None:
            self.signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.signal(signal.SIGKILL)
                self.popen.wait()
        self._stdout.close()
        self._stderr.close()
        return self.popen.returncode


@contextlib.contextmanager
def started(args: list[str], log_dir: Path, name: str) -> Iterator[Process]:
    process = Process(args, log_dir, name)
    try:
        yield process
    finally:
        process.stop()


def wait_until(condition, timeout_s: float, what: str, interval_s: float = 0.05):  # type: ignore[no-untyped-def]
    """Poll ``condition`` until it returns a truthy value; fail with ``what`` at the deadline."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(interval_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
