# One image for every process of a formation: `formation plant ...`,
# `formation companion ...` (see `formation compose` and docker/compose.yaml).
#
# With a registry:     docker build -f docker/Dockerfile -t formation-sitl .
# Without one (wheels built on the host, base image from Debian's packages):
#   docker/base-image.sh                       # formation-sitl-base:bookworm, once
#   docker/wheels.sh                           # docker/wheels/{deps,project}
#   docker build -f docker/Dockerfile -t formation-sitl \
#       --build-arg BASE_IMAGE=formation-sitl-base:bookworm .
# Nothing inside the build reaches the network when docker/wheels holds the
# project's wheel and its dependencies' (pip install --no-index); with empty
# docker/wheels folders pip installs from the registry, the same packages.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

# The image's own user (non-root); compose runs it as ${FORMATION_UID:-1000}.
ARG UID=1000
ARG GID=1000
RUN groupadd --gid "${GID}" formation \
    && useradd --uid "${UID}" --gid "${GID}" --no-create-home --home-dir /nonexistent \
       --shell /usr/sbin/nologin formation

ENV VIRTUAL_ENV=/opt/formation \
    PATH=/opt/formation/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1
RUN python3 -m venv /opt/formation

# Runtime dependencies only (no pytest, ruff, mypy, MAVProxy, MAVSDK). Offline, the
# dependencies' wheels come first, in a layer of their own that a change to the
# project's code does not invalidate; then the project's wheel, or its sources.
# (pip writes every module's bytecode as it installs: the image's user could not.)
COPY docker/wheels/deps/ /tmp/deps/
RUN if ls /tmp/deps/*.whl >/dev/null 2>&1; then \
        pip install --no-index --no-deps /tmp/deps/*.whl; \
    fi \
    && rm -rf /tmp/deps
COPY docker/wheels/project/ /tmp/project/
COPY pyproject.toml README.md /tmp/src/
COPY mavlink_dialect /tmp/src/mavlink_dialect
COPY companion /tmp/src/companion
COPY sitl_plant /tmp/src/sitl_plant
COPY formation /tmp/src/formation
RUN if ls /tmp/project/formation_sitl-*.whl >/dev/null 2>&1; then \
        pip install --no-index --no-deps /tmp/project/formation_sitl-*.whl; \
    else \
        pip install /tmp/src; \
    fi \
    && pip check \
    && rm -rf /tmp/project /tmp/src

COPY configs /opt/formation/configs
USER formation
WORKDIR /tmp
ENTRYPOINT ["formation"]
CMD ["--help"]
