#!/usr/bin/env bash
# Prepare what docker/Dockerfile needs without any container registry:
#  1. the base image shearloop-base:bookworm (Debian bookworm minbase + python3 + python3-venv),
#     made with debootstrap from the apt mirror this machine uses and `docker import`
#     (skipped when the image exists; --force-base rebuilds it);
#  2. wheels of the project and all its dependencies in docker/.build/wheels (pip on the host;
#     wheels already there are reused, stale ones dropped, the project's own wheel always rebuilt).
# Needs root (debootstrap), docker, and a host Python 3.11 (the base's Python) with pip.
# Env: BASE_IMAGE (default shearloop-base:bookworm), MIRROR (default: from apt's sources),
#      PYTHON (default: the project's .venv python if present, else python3).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
repo="$(dirname "$here")"
build="$here/.build"
BASE_IMAGE="${BASE_IMAGE:-shearloop-base:bookworm}"
force_base=0
for a in "$@"; do
  case "$a" in
    --force-base) force_base=1 ;;
    *) echo "usage: $0 [--force-base]" >&2; exit 2 ;;
  esac
done
mkdir -p "$build"

if [[ $force_base == 1 ]] || ! docker image inspect "$BASE_IMAGE" >/dev/null 2>&1; then
  if [[ -z "${MIRROR:-}" ]]; then
    # (grep exits 2 when one of the files is missing, e.g. no /etc/apt/sources.list: not an error here)
    MIRROR="$( { grep -hoE '^(URIs:|deb) +[^ ]+' /etc/apt/sources.list /etc/apt/sources.list.d/* 2>/dev/null || true; } \
              | grep -v security | head -1 | awk '{print $NF}')"
    MIRROR="${MIRROR:-http://deb.debian.org/debian}"
  fi
  command -v debootstrap >/dev/null || DEBIAN_FRONTEND=noninteractive apt-get install -y debootstrap \
    || { DEBIAN_FRONTEND=noninteractive apt-get update && DEBIAN_FRONTEND=noninteractive apt-get install -y debootstrap; } \
    || { echo "build-base.sh: error: debootstrap is missing and could not be installed" >&2; exit 1; }
  rm -rf "$build/rootfs"
  echo "debootstrap bookworm from $MIRROR ..."
  t0=$SECONDS
  debootstrap --variant=minbase --include=python3,python3-venv bookworm "$build/rootfs" "$MIRROR" \
    > "$build/debootstrap.log" 2>&1 || { tail -20 "$build/debootstrap.log"; exit 1; }
  rm -rf "$build/rootfs/var/cache/apt/archives/"*.deb "$build/rootfs/var/lib/apt/lists/"*
  tar -C "$build/rootfs" -c . | docker import - "$BASE_IMAGE" >/dev/null
  rm -rf "$build/rootfs"
  echo "base image $BASE_IMAGE built in $((SECONDS - t0)) s"
else
  echo "base image $BASE_IMAGE present"
fi

if [[ -z "${PYTHON:-}" ]]; then
  if [[ -x "$repo/.venv/bin/python" ]]; then PYTHON="$repo/.venv/bin/python"; else PYTHON=python3; fi
fi
pyver="$("$PYTHON" -c 'import sys; print("%d.%d" % sys.version_info[:2])')"
[[ "$pyver" == "3.11" ]] || echo "warning: host Python is $pyver, the base image has 3.11: wheels may not fit" >&2
t0=$SECONDS
# dependencies in .build/wheels (one image layer, cached while they do not change), the project
# itself in .build/project (rebuilt every time: a small layer of its own)
# The wheels pip resolves now go to a fresh folder (those already built are reused through
# --find-links) that then replaces the old one: wheels left from an earlier resolution (a package
# PyPI has since released anew) would otherwise sit beside the new ones, and the image's
# `pip install /wheels/*.whl` refuses two versions of one package.
mkdir -p "$build/wheels" "$build/project"
rm -rf "$build/wheels.new" && mkdir "$build/wheels.new"
rm -f "$build/wheels"/shearloop-*.whl "$build/project"/*.whl
"$PYTHON" -m pip wheel --find-links "$build/wheels" -w "$build/wheels.new" "$repo" > "$build/wheel.log" 2>&1 \
  || { tail -30 "$build/wheel.log"; exit 1; }
rm -rf "$build/wheels" && mv "$build/wheels.new" "$build/wheels"
mv "$build/wheels"/shearloop-*.whl "$build/project/"
echo "wheels ready in $build/wheels + $build/project ($(ls "$build/wheels" | wc -l) + 1 files, $((SECONDS - t0)) s)"
