"""Child processes of a run: the plant and one companion per UAV.

Every child gets its own session (a Ctrl-C at the terminal reaches only the
orchestrator, which stops the children in order: plant first, so that its
records are complete, then the companions) and ``--parent-pid``, so that a
child whose orchestrator died stops by itself instead of running on.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import IO

FORMATION = [sys.executable, "-m", "formation.cli"]


class Child:
    """One child process with its stderr kept in the run directory."""

    def __init__(
        self,
        name: str,
        args: list[str],
        log_dir: Path,
        capture_stdout: bool,
        *,
        control: bool = False,
        append_log: bool = False,
    ) -> None:
        """``control``: a pipe to the child's stdin (``send``); ``append_log``: a restarted
        process adds to the log of the one before it."""
        self.name = name
        self.stderr_path = log_dir / f"{name}.log"
        self._stderr: IO[str] = open(self.stderr_path, "a" if append_log else "w")  # noqa: SIM115
        if append_log:
            print(f"--- {name} restarted", file=self._stderr, flush=True)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.popen = subprocess.Popen(
            [*args, "--parent-pid", str(os.getpid())],
            stdin=subprocess.PIPE if control else subprocess.DEVNULL,
            stdout=subprocess.PIPE if capture_stdout else subprocess.DEVNULL,
            stderr=self._stderr,
            env=env,
            start_new_session=True,
            text=True,
        )

    @property
    def process(self) -> Child:
        """The process itself (a worker's companions name their worker)."""
        return self

    @property
    def stdout(self) -> IO[str]:
        assert self.popen.stdout is not None
        return self.popen.stdout

    def poll(self) -> int | None:
        return self.popen.poll()

    def send(self, line: str) -> None:
        """A line to the child's control pipe (lost if the child is gone)."""
        stdin = self.popen.stdin
        if stdin is None:
            return
        with contextlib.suppress(BrokenPipeError, ValueError, OSError):
            stdin.write(line + "\n")
            stdin.flush()

    def kill(self) -> None:
        """SIGKILL, as a crash would: the child writes nothing more."""
        if self.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.popen.kill()

    def terminate(self) -> None:
        if self.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.popen.send_signal(signal.SIGTERM)

    def wait(self, timeout_s: float) -> int:
        """Wait for the exit; past ``timeout_s`` the child is killed."""
        try:
            return self.popen.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            return self.popen.wait()

    def log_tail(self, lines: int = 5) -> str:
        if not self._stderr.closed:
            self._stderr.flush()
        text = self.stderr_path.read_text(errors="replace").strip().splitlines()
        return "\n".join(text[-lines:])

    def close(self) -> None:
        for stream in (self.popen.stdin, self.popen.stdout):
            if stream is not None:
                with contextlib.suppress(OSError):
                    stream.close()
        self._stderr.close()


def stop_all(children: list[Child], timeout_s: float = 10.0) -> None:
    """SIGTERM, in order, each child still running; kill what does not stop in time."""
    for child in children:
        child.terminate()
        child.wait(timeout_s)
