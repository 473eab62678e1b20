#!/usr/bin/env bash
# The wheels docker/Dockerfile installs with pip --no-index, built on this machine
# (where the package registry is reached): the project's wheel into
# docker/wheels/project, its runtime dependencies' into docker/wheels/deps, at the
# versions the given Python's environment has installed (so that a container computes
# what the host does, bit for bit).
#
#   docker/wheels.sh [PYTHON [WHEELS_DIR]]   # default .venv/bin/python, docker/wheels
#
# The image's Python is 3.11 (Debian bookworm's, or python:3.11-slim): PYTHON must be
# a 3.11 too, or its compiled wheels do not install there.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
python="${1:-$repo/.venv/bin/python}"
[[ -x "$python" ]] || python="$(command -v python3)"
wheels="${2:-$repo/docker/wheels}"
version="$("$python" -c 'import sys; print("%d.%d" % sys.version_info[:2])')"
if [[ "$version" != "3.11" ]]; then
    echo "docker/wheels.sh: $python is Python $version; the image's is 3.11" >&2
    exit 1
fi
work="$(mktemp -d "${TMPDIR:-/tmp}/formation-wheels.XXXXXX")"
trap 'rm -rf "$work"' EXIT

# From a clean copy: setuptools reuses a build/ folder it finds in the tree.
mkdir -p "$work/src"
tar -C "$repo" --exclude=__pycache__ --exclude='*.pyc' -c \
    pyproject.toml README.md mavlink_dialect companion sitl_plant formation \
    | tar -C "$work/src" -x
"$python" -m pip freeze --exclude-editable >"$work/constraints.txt"
"$python" -m pip wheel --quiet --wheel-dir "$work/out" \
    --constraint "$work/constraints.txt" "$work/src"

mkdir -p "$wheels/deps" "$wheels/project"
rm -f "$wheels"/deps/*.whl "$wheels"/project/*.whl
mv "$work"/out/formation_sitl-*.whl "$wheels/project/"
mv "$work"/out/*.whl "$wheels/deps/"
echo "$wheels: $(ls "$wheels/deps" | grep -c '\.whl$') dependencies, $(ls "$wheels/project")"
