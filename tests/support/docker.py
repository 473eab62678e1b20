"""The docker engine for tests: whether there is one, the compose tool, the project's
image built as a user without a registry builds it, and compose projects that are
always taken down.

The image: ``docker/base-image.sh`` (a Debian bookworm from Debian's packages, cached by
its tag), ``docker/wheels.sh`` (the project's wheel and its dependencies' built on the
host at the versions this environment runs, so that the containers compute what the
host does, bit for bit) into a copy of the source tree, and ``docker/Dockerfile`` with
``--build-arg BASE_IMAGE``: nothing inside the build reaches the network.
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
BASE_TAG = os.environ.get("FORMATION_BASE_IMAGE", "formation-sitl-base:bookworm")
IMAGE = "formation-sitl:test"


def _run(
    args: list[str], timeout_s: float = 60.0, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    environment = {**os.environ, **(env or {})}
    if os.geteuid() != 0:  # the containers write the run folder as this user
        environment.setdefault("FORMATION_UID", str(os.getuid()))
        environment.setdefault("FORMATION_GID", str(os.getgid()))
    return subprocess.run(
        args, capture_output=True, text=True, timeout=timeout_s, check=False, env=environment
    )


@functools.cache
def engine_problem() -> str | None:
    """Why the tests cannot use a docker engine here, or None when they can."""
    if shutil.which("docker") is None:
        return "no docker command on this machine"
    try:
        info = _run(["docker", "info", "--format", "{{.ServerVersion}}"], 30)
    except subprocess.TimeoutExpired:
        return "docker info did not answer within 30 s"
    if info.returncode != 0 or not info.stdout.strip():
        said = (info.stderr.strip().splitlines() or ["no server version"])[-1]
        return f"docker info failed: {said}"
    if compose_command() is None:
        return "neither `docker compose` nor `docker-compose` is installed"
    return None


@functools.cache
def compose_command() -> tuple[str, ...] | None:
    """``docker compose`` (the plugin) where it is, else ``docker-compose``."""
    with contextlib.suppress(OSError, subprocess.TimeoutExpired):
        if _run(["docker", "compose", "version"], 30).returncode == 0:
            return ("docker", "compose")
    if shutil.which("docker-compose") is not None:
        return ("docker-compose",)
    return None


def needs_engine() -> pytest.MarkDecorator:
    problem = engine_problem()
    return pytest.mark.skipif(problem is not None, reason=f"no docker engine: {problem}")


def _base_image() -> str:
    if _run(["docker", "image", "inspect", BASE_TAG]).returncode == 0:
        return BASE_TAG
    if os.geteuid() != 0:
        pytest.skip(f"the base image {BASE_TAG} is missing and docker/base-image.sh needs root")
    if shutil.which("debootstrap") is None and shutil.which("apt-get") is None:
        pytest.skip(f"the base image {BASE_TAG} is missing, and no debootstrap or apt-get")
    built = _run(["bash", str(REPO / "docker" / "base-image.sh"), BASE_TAG], 900)
    assert built.returncode == 0, built.stdout + built.stderr
    return BASE_TAG


CONTEXT_FILES = ("pyproject.toml", "README.md", ".dockerignore")
CONTEXT_DIRS = ("mavlink_dialect", "companion", "sitl_plant", "formation", "configs", "docker")


@functools.cache
def build_context() -> Path:
    """A copy of the source tree as the image is built from it, with its wheels
    (``docker/wheels.sh`` into the copy): the tests never write into the tree, and a
    later build from the tree never picks up the tests' wheels. Removed at exit."""
    context = Path(tempfile.mkdtemp(prefix="formation-image-"))
    atexit.register(shutil.rmtree, context, True)
    for name in CONTEXT_FILES:
        shutil.copy2(REPO / name, context / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.whl", "*.partial")
    for name in CONTEXT_DIRS:
        shutil.copytree(REPO / name, context / name, ignore=ignore)
    script = str(REPO / "docker" / "wheels.sh")
    built = _run(["bash", script, sys.executable, str(context / "docker" / "wheels")], 900)
    assert built.returncode == 0, built.stdout + built.stderr
    return context


@functools.cache
def formation_image() -> str:
    """The project's image, built once per test session (docker caches its layers)."""
    if sys.version_info[:2] != (3, 11):
        pytest.skip(
            f"the image's Python is 3.11, this one {sys.version_info[0]}.{sys.version_info[1]}: "
            "its compiled wheels would not install there"
        )
    base = _base_image()
    context = build_context()
    args = ["docker", "build", "--quiet", "-f", str(context / "docker" / "Dockerfile")]
    args += ["-t", IMAGE, "--build-arg", f"BASE_IMAGE={base}", str(context)]
    built = _run(args, 1200)
    assert built.returncode == 0, built.stdout + built.stderr
    return IMAGE


@dataclass
class ComposeProject:
    name: str
    file: Path

    def command(self, *args: str) -> list[str]:
        tool = compose_command()
        assert tool is not None
        return [*tool, "-p", self.name, "-f", str(self.file), *args]

    def run(
        self, *args: str, timeout_s: float = 120.0, env: dict[str, str] | None = None
    ) -> subprocess.CompletedProcess[str]:
        return _run(self.command(*args), timeout_s, env)

    def container(self, service: str) -> str:
        """The container id of ``service`` (asked of docker itself: the compose tool
        takes seconds to start on a loaded machine)."""
        labels = [f"com.docker.compose.project={self.name}"]
        labels.append(f"com.docker.compose.service={service}")
        args = ["docker", "ps", "-a", "-q", "--no-trunc"]
        found = _run([*args, *(a for label in labels for a in ("--filter", f"label={label}"))])
        assert found.returncode == 0 and found.stdout.strip(), found.stdout + found.stderr
        return found.stdout.split()[0]

    def logs(self) -> str:
        return self.run("logs", "--no-color").stdout


@contextlib.contextmanager
def compose_project(name: str, file: Path) -> Iterator[ComposeProject]:
    """A compose project, taken down (containers, network) however the block ends."""
    project = ComposeProject(name, file)
    try:
        yield project
    finally:
        project.run("down", "--volumes", "--timeout", "5", timeout_s=120)


def docker(*args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    return _run(["docker", *args], timeout_s)


def writable_by_image(path: Path) -> None:
    """The containers' user writes the run directory: as root, give the image's own
    user (1000) the folder; otherwise the containers run as this user (``_run``)."""
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() == 0:
        os.chown(path, 1000, 1000)
