#!/usr/bin/env bash
# A local base image for docker/Dockerfile, for machines with no container registry:
# a minimal Debian bookworm with python3, python3-venv and pip, from Debian's packages
# (debootstrap), made an image with `docker import`. Cached by its tag: built only when
# the engine does not have it already (--force builds it again).
#
#   docker/base-image.sh [--force] [TAG]       # TAG: formation-sitl-base:bookworm
#   docker build -f docker/Dockerfile --build-arg BASE_IMAGE=TAG -t formation-sitl .
#
# Needs root (debootstrap) and the Debian mirror (MIRROR, default deb.debian.org);
# installs debootstrap with apt-get when it is missing. Prints the tag on its last line.
set -euo pipefail

force=0
if [[ "${1:-}" == "--force" ]]; then
    force=1
    shift
fi
tag="${1:-formation-sitl-base:bookworm}"
suite="${SUITE:-bookworm}"
mirror="${MIRROR:-http://deb.debian.org/debian}"

if [[ $force == 0 ]] && docker image inspect "$tag" >/dev/null 2>&1; then
    echo "base-image: $tag is there already" >&2
    echo "$tag"
    exit 0
fi
if [[ $(id -u) != 0 ]]; then
    echo "base-image: debootstrap needs root (sudo $0)" >&2
    exit 1
fi
if ! command -v debootstrap >/dev/null; then
    if ! command -v apt-get >/dev/null; then
        echo "base-image: no debootstrap, and no apt-get to install it with" >&2
        exit 1
    fi
    echo "base-image: installing debootstrap (apt-get)" >&2
    DEBIAN_FRONTEND=noninteractive apt-get update -q >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q debootstrap >/dev/null
fi

root="$(mktemp -d "${TMPDIR:-/tmp}/formation-base.XXXXXX")"
trap 'rm -rf --one-file-system "$root"' EXIT
echo "base-image: debootstrap $suite from $mirror (about a minute)" >&2
debootstrap --variant=minbase --include=python3,python3-venv,python3-pip \
    "$suite" "$root/fs" "$mirror" >"$root/debootstrap.log" 2>&1 || {
    tail -20 "$root/debootstrap.log" >&2
    echo "base-image: debootstrap failed" >&2
    exit 1
}
# What an image does not need: package caches and lists, documentation.
rm -rf "$root"/fs/var/cache/apt/archives/*.deb "$root"/fs/var/lib/apt/lists/* \
    "$root"/fs/usr/share/doc "$root"/fs/usr/share/man "$root"/fs/usr/share/locale
tar --numeric-owner -C "$root/fs" -c . | docker import \
    --change 'ENV LANG=C.UTF-8' \
    --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'CMD ["python3"]' \
    --message "formation-sitl base: debootstrap --variant=minbase $suite + python3" \
    - "$tag" >/dev/null
echo "base-image: built $tag" >&2
echo "$tag"
