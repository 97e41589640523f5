#!/usr/bin/env bash
# Build (once) and enter a Debian 13 (trixie) root filesystem holding Debian's `blender` (4.3.2).
#
#   bash tests/realblender/rootfs.sh ensure        build the rootfs unless its stamp is present
#   bash tests/realblender/rootfs.sh run CMD...    run CMD inside it (unshare + chroot, no mounts by hand)
#
# ROOTFS (default /var/cache/raycomplex-trixie) lives outside the repository and is reused when its
# stamp file says the package list below is installed. Recipe and figures: shared notes on Blender
# (debootstrap --variant=minbase about 25 s, apt-get about 45 s, 1.5 GB in all). Needs root.
set -euo pipefail

ROOTFS="${RAYCOMPLEX_TRIXIE:-/var/cache/raycomplex-trixie}"
MIRROR="${RAYCOMPLEX_DEBIAN_MIRROR:-http://deb.debian.org/debian}"
PACKAGES="blender python3-numpy python3-scipy xvfb xauth libgl1-mesa-dri libegl-mesa0 libglx-mesa0 netpbm"
STAMP="$ROOTFS/.raycomplex-rootfs-v1"

log() { printf '[rootfs] %s\n' "$*" >&2; }

retry() {  # retry N CMD...: mirrors fail now and then
    local n="$1" i; shift
    for i in $(seq 1 "$n"); do
        "$@" && return 0
        log "attempt $i of $n failed: $*"
        sleep $((5 * i))
    done
    return 1
}

run_in() {
    unshare --mount --pid --fork --mount-proc="$ROOTFS/proc" \
        chroot "$ROOTFS" env -i PATH=/usr/sbin:/usr/bin:/sbin:/bin HOME=/root LANG=C.UTF-8 \
        DEBIAN_FRONTEND=noninteractive "$@"
}

ensure() {
    if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$PACKAGES" ]; then
        log "reusing $ROOTFS"
        return 0
    fi
    [ "$(id -u)" -eq 0 ] || { log "needs root to build $ROOTFS"; exit 3; }
    command -v debootstrap >/dev/null 2>&1 || apt-get install -y -qq debootstrap </dev/null >/dev/null
    local t0=$SECONDS
    if [ ! -f "$ROOTFS/.raycomplex-debootstrap" ]; then
        log "debootstrap trixie into $ROOTFS"
        mkdir -p "$(dirname "$ROOTFS")"
        retry 3 sh -c 'rm -rf "$1" && debootstrap --variant=minbase trixie "$1" "$2" >/dev/null' _ "$ROOTFS" "$MIRROR"
        touch "$ROOTFS/.raycomplex-debootstrap"
    fi
    cp /etc/resolv.conf "$ROOTFS/etc/resolv.conf"
    ln -sf ../proc/self/mounts "$ROOTFS/etc/mtab"
    log "apt-get install $PACKAGES"
    retry 3 run_in apt-get update -qq
    # shellcheck disable=SC2086
    retry 3 run_in apt-get install -y -qq --no-install-recommends $PACKAGES >/dev/null
    run_in apt-get clean
    printf '%s\n' "$PACKAGES" >"$STAMP"
    log "rootfs ready in $((SECONDS - t0)) s"
}

case "${1:-}" in
    ensure) ensure ;;
    run) shift; run_in "$@" ;;
    path) echo "$ROOTFS" ;;
    *) echo "usage: $0 ensure | run CMD... | path" >&2; exit 2 ;;
esac
