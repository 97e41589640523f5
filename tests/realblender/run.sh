#!/usr/bin/env bash
# The real-Blender lane: Debian 13's blender 4.3.2 in a cached trixie rootfs (rootfs.sh), on this
# checkout. Usage: bash tests/realblender/run.sh OUT_DIR   (OUT_DIR gets logs, JSON and PNGs)
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
OUT="$(mkdir -p "$1" && cd "$1" && pwd)"
bash "$HERE/rootfs.sh" ensure
R="$(bash "$HERE/rootfs.sh" path)"
rm -rf "$R/opt/rc" "$R/opt/rc-out"
mkdir -p "$R/opt/rc"
(cd "$ROOT" && tar cf - --exclude=__pycache__ raycomplex_addon scripts blender_manifest.toml tests/realblender) | tar xf - -C "$R/opt/rc"
cp /etc/resolv.conf "$R/etc/resolv.conf" 2>/dev/null || true
bash "$HERE/rootfs.sh" run /bin/sh /opt/rc/tests/realblender/inner.sh
rm -rf "$OUT"/*
cp -r "$R/opt/rc-out/." "$OUT/"
