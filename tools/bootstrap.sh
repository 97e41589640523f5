#!/usr/bin/env bash
# RayComplex set-up and entry points: the README's two set-up commands, and the benchmark's.
#
#   bash tools/bootstrap.sh main   set everything up, then run the main job
#                                  (scripts/sweep.py -- paper --quick: the paper's Tables 3-6, reduced)
#   bash tools/bootstrap.sh test   set everything up, then run every test lane
#   bash tools/bootstrap.sh peers [ARGS]
#                                  set everything up, add the benchmark peers (requirements/peers.txt,
#                                  embreex, into .venv/core; the BVH tree comes with .venv/blender's
#                                  bpy), then run scripts/bench.py -- peers ARGS (issue 8)
#
# Set-up (idempotent; a second run with unchanged requirements only checks stamps):
#   1. apt libraries the bpy wheel links against (and pythonX.Y-venv), only those missing;
#   2. .venv/core     requirements/core.txt + requirements/test.txt   (no bpy)
#   3. .venv/blender  requirements/blender-pyXY.txt + requirements/test.txt
#      (the bpy wheel matching the interpreter: 3.11 -> bpy 4.5 LTS, 3.13 -> bpy 5.x)
#   4. the project itself into both venvs, editable (pip install -e . --no-deps): every process
#      of a venv imports this checkout without PYTHONPATH, e.g. a Dask scheduler and its workers
#      started with .venv/core/bin/dask (README, "Sweeps on a Dask cluster")
#
# Environment: PYTHON (default python3) picks the interpreter the venvs are made from.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

PYTHON="${PYTHON:-python3}"
VENV_ROOT="$ROOT/.venv"
CORE_VENV="$VENV_ROOT/core"
BLENDER_VENV="$VENV_ROOT/blender"
STAMP_NAME=".raycomplex-stamp"

# Shared libraries the bpy wheel needs from the system (found with readelf/ldd on its .so files
# and on what `import bpy` maps): X11 client libraries and the GL dispatch libraries.
APT_PACKAGES=(
    libx11-6 libxext6 libxi6 libxrender1 libxfixes3 libxxf86vm1 libxkbcommon0
    libsm6 libice6 libxt6 libgl1 libglx0 libopengl0 libegl1
)

log() { printf '[bootstrap] %s\n' "$*"; }
die() { printf '[bootstrap] error: %s\n' "$*" >&2; exit 1; }

usage() {
    cat <<'EOF'
usage: bash tools/bootstrap.sh main|test|peers [ARGS]

  main   set up everything, then run the main job: scripts/sweep.py -- paper --quick
  test   set up everything, then run all tests (core lane and Blender lane)
  peers  set up everything and the benchmark peers (embreex into .venv/core), then run
         scripts/bench.py -- peers ARGS (e.g. --n 100000 --c 5 --rays 1000000)
EOF
}

# --------------------------------------------------------------------------- interpreter
check_python() {
    command -v "$PYTHON" >/dev/null 2>&1 || die "no '$PYTHON' on PATH (set PYTHON=/path/to/python3.11)"
    PY_VERSION="$("$PYTHON" -c 'import sys; print("%d.%d" % sys.version_info[:2])')"
    case "$PY_VERSION" in
        3.11) BLENDER_REQ="requirements/blender-py311.txt" ;;
        3.13) BLENDER_REQ="requirements/blender-py313.txt" ;;
        *) die "Python $PY_VERSION ($(command -v "$PYTHON")): bpy wheels exist for Python 3.11 (bpy 4.5 LTS) \
and 3.13 (bpy 5.x) only; run with PYTHON=/path/to/python3.11 or python3.13" ;;
    esac
    log "python: $("$PYTHON" -c 'import sys; print(sys.executable, sys.version.split()[0])'); bpy from $BLENDER_REQ"
}

# --------------------------------------------------------------------------- apt
apt_missing() {
    # Print the packages of "$@" that dpkg does not report as installed.
    local p
    for p in "$@"; do
        dpkg-query -W -f='${Status}\n' "$p" 2>/dev/null | grep -q '^install ok installed$' || printf '%s\n' "$p"
    done
}

ensure_apt() {
    local wanted=("${APT_PACKAGES[@]}")
    if ! "$PYTHON" -c 'import venv, ensurepip' >/dev/null 2>&1; then
        # Debian's own python3 ships venv's pip bootstrap separately.
        wanted+=("python${PY_VERSION}-venv")
    fi
    if ! command -v dpkg-query >/dev/null 2>&1; then
        log "apt: no dpkg on this machine; skipping (the bpy wheel needs: ${APT_PACKAGES[*]})"
        return 0
    fi
    local missing
    mapfile -t missing < <(apt_missing "${wanted[@]}")
    if [ "${#missing[@]}" -eq 0 ]; then
        log "apt: all ${#wanted[@]} packages present"
        return 0
    fi
    log "apt: installing ${missing[*]}"
    local sudo=()
    if [ "$(id -u)" -ne 0 ]; then
        command -v sudo >/dev/null 2>&1 || die "not root and no sudo: install ${missing[*]} by hand"
        sudo=(sudo)
    fi
    export DEBIAN_FRONTEND=noninteractive
    "${sudo[@]}" apt-get update -qq </dev/null
    "${sudo[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}" </dev/null >/dev/null
    mapfile -t missing < <(apt_missing "${wanted[@]}")
    [ "${#missing[@]}" -eq 0 ] || die "apt: still missing after install: ${missing[*]}"
}

# --------------------------------------------------------------------------- venvs
requirements_hash() {
    # Hash of everything a venv's content depends on: interpreter, this script's version of the
    # install command, and the requirement files themselves.
    {
        "$PYTHON" -c 'import sys; print(sys.executable, sys.version)'
        echo "install-v1"
        local f
        for f in "$@"; do echo "== $f"; cat "$f"; done
    } | sha256sum | cut -d' ' -f1
}

shared_venv() {
    # True when DIR is reached through a link leading out of this checkout (a git worktree whose
    # .venv links to the main checkout's): such a venv belongs to that checkout and is never
    # rebuilt or re-pointed from here (rm -rf through the link would delete it for everyone).
    local dir="$1" real
    real="$(readlink -f "$dir" 2>/dev/null || echo "$dir")"
    case "$real" in "$(cd "$ROOT" && pwd -P)"/*) return 1 ;; *) return 0 ;; esac
}

ensure_venv() {
    # ensure_venv NAME DIR REQ...
    local name="$1" dir="$2"; shift 2
    local hash stamp="$dir/$STAMP_NAME"
    hash="$(requirements_hash "$@")"
    if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$hash" ] && [ -x "$dir/bin/python" ]; then
        log "venv $name: up to date ($dir)"
        return 0
    fi
    if shared_venv "$dir"; then
        [ -x "$dir/bin/python" ] || die "venv $name: $dir links to $(readlink -f "$dir"), which has no bin/python; set it up from its own checkout"
        log "venv $name: $dir links to $(readlink -f "$dir") (another checkout's): used as it is, not rebuilt from here"
        return 0
    fi
    log "venv $name: creating $dir from $*"
    rm -rf "$dir"
    mkdir -p "$VENV_ROOT"
    "$PYTHON" -m venv "$dir"
    local req_args=() f
    for f in "$@"; do req_args+=(-r "$f"); done
    "$dir/bin/python" -m pip install --quiet --no-input --disable-pip-version-check \
        --prefer-binary "${req_args[@]}" </dev/null
    "$dir/bin/python" -m pip check >/dev/null || die "venv $name: pip check found broken requirements"
    printf '%s\n' "$hash" >"$stamp"
    log "venv $name: ready"
}

ensure_project() {
    # ensure_project NAME DIR: this checkout installed editable into the venv DIR.  Stamped with the
    # checkout's path and pyproject.toml (an editable install follows the sources by itself); the
    # stamp lives in the venv, so a rebuilt venv reinstalls.  The build backend (setuptools, from
    # pyproject.toml) is fetched by pip into an isolated build environment.
    local name="$1" dir="$2" hash where stamp="$2/.raycomplex-project-stamp"
    hash="$({ echo "editable-v1 $ROOT"; cat pyproject.toml; } | sha256sum | cut -d' ' -f1)"
    if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$hash" ]; then
        log "project in $name: up to date (editable, $ROOT)"
        return 0
    fi
    if shared_venv "$dir"; then  # its editable install stays the other checkout's; the jobs put $ROOT first on PYTHONPATH
        log "project in $name: shared venv, left installed as it is; the jobs here run $ROOT through PYTHONPATH"
        return 0
    fi
    log "project in $name: pip install -e $ROOT --no-deps"
    "$dir/bin/python" -m pip install --quiet --no-input --disable-pip-version-check --no-deps -e "$ROOT" </dev/null
    # seen as a Dask scheduler sees it: another folder, no PYTHONPATH
    where="$(cd / && env -u PYTHONPATH PYTHONNOUSERSITE=1 "$dir/bin/python" -c \
        'import raycomplex_addon; print(raycomplex_addon.__path__[0])')" || die "project in $name: does not import"
    [ "$(cd "$where" && pwd -P)" = "$(cd "$ROOT/raycomplex_addon" && pwd -P)" ] || die "project in $name: imports $where, not $ROOT/raycomplex_addon"
    printf '%s\n' "$hash" >"$stamp"
    log "project in $name: ready"
}

setup() {
    local t0=$SECONDS
    check_python
    ensure_apt
    ensure_venv core "$CORE_VENV" requirements/core.txt requirements/test.txt
    ensure_venv blender "$BLENDER_VENV" "$BLENDER_REQ" requirements/test.txt
    ensure_project core "$CORE_VENV"
    ensure_project blender "$BLENDER_VENV"
    # The core venv must not see Blender: that is what its lane proves.
    if "$CORE_VENV/bin/python" -c 'import importlib.util, sys; sys.exit(importlib.util.find_spec("bpy") is None)'; then
        die "bpy is importable in $CORE_VENV; remove it (rm -rf $CORE_VENV) and run again"
    fi
    log "set-up done in $((SECONDS - t0)) s"
}

ensure_peers() {
    # The benchmark's peers on top of the core venv, with their own stamp (a rebuilt core venv
    # loses them and its stamp with them).  Not needed by the core or the tests.
    local hash stamp="$CORE_VENV/.raycomplex-peers-stamp"
    hash="$(requirements_hash requirements/peers.txt)"
    if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$hash" ]; then
        log "peers: up to date (requirements/peers.txt in $CORE_VENV)"
        return 0
    fi
    log "peers: installing requirements/peers.txt into $CORE_VENV"
    "$CORE_VENV/bin/python" -m pip install --quiet --no-input --disable-pip-version-check \
        --prefer-binary -r requirements/peers.txt </dev/null
    "$CORE_VENV/bin/python" -m pip check >/dev/null || die "peers: pip check found broken requirements"
    "$CORE_VENV/bin/python" -c 'import embreex.rtcore_scene' || die "peers: embreex does not import"
    printf '%s\n' "$hash" >"$stamp"
    log "peers: ready"
}

# --------------------------------------------------------------------------- jobs
run_main() {
    [ -f scripts/sweep.py ] || die "scripts/sweep.py is missing"
    log "main: .venv/core/bin/python scripts/sweep.py -- paper --quick --out results/paper-quick"
    PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}" exec "$CORE_VENV/bin/python" scripts/sweep.py -- paper --quick --out results/paper-quick
}

run_peers() {
    [ -f scripts/bench.py ] || die "scripts/bench.py is missing"
    log "peers: .venv/core/bin/python scripts/bench.py -- peers $*"
    PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}" RAYCOMPLEX_BLENDER_PYTHON="$BLENDER_VENV/bin/python" \
        exec "$CORE_VENV/bin/python" scripts/bench.py -- peers "$@"
}

run_tests() {
    REPORTS="$(mktemp -d)"
    trap 'rm -rf "$REPORTS"' EXIT
    local reports="$REPORTS"
    local names=() codes=() numpys=() failed=0 i=0

    # lane NAME VENV PATH: one pytest run; exit code 5 (nothing collected) is a failure too.
    lane() {
        local name="$1" venv="$2" path="$3" code=0 np
        np="$("$venv/bin/python" -c 'import numpy; print(numpy.__version__)')"
        printf '\n[bootstrap] ===== lane %s: pytest %s in %s (numpy %s) =====\n' "$name" "$path" "${venv#"$ROOT"/}" "$np"
        if [ ! -d "$path" ]; then
            printf '[bootstrap] %s does not exist\n' "$path"
            code=5
        else
            (cd "$ROOT" && "$venv/bin/python" -m pytest -ra --junitxml="$reports/$i.xml" "$path" </dev/null) || code=$?
        fi
        names+=("$name"); codes+=("$code"); numpys+=("$np"); i=$((i + 1))
        [ "$code" -eq 0 ] || failed=1
    }

    lane "core (no bpy)" "$CORE_VENV" tests/core
    lane "blender" "$BLENDER_VENV" tests/blender
    lane "core on bpy's numpy" "$BLENDER_VENV" tests/core
    # Debian 13's real Blender 4.3.2 with its UI, in a trixie rootfs cached under
    # /var/cache/raycomplex-trixie (first run about 3 min and 1.5 GB, later runs about 1 min);
    # its tests skip without root; RAYCOMPLEX_REALBLENDER=0 skips them.
    lane "real blender" "$CORE_VENV" tests/realblender

    printf '\n[bootstrap] ===== summary =====\n'
    local j what
    for j in "${!names[@]}"; do
        case "${codes[$j]}" in
            0) what="ok" ;;
            5) what="FAILED (exit 5: no tests collected)" ;;
            *) what="FAILED (pytest exit ${codes[$j]})" ;;
        esac
        printf '[bootstrap]   %-22s numpy %-8s %s\n' "${names[$j]}" "${numpys[$j]}" "$what"
    done
    # Totals over every lane, from pytest's own junit reports.
    "$CORE_VENV/bin/python" - "$reports" <<'EOF'
import sys, pathlib, xml.etree.ElementTree as ET
t = f = s = 0
for p in sorted(pathlib.Path(sys.argv[1]).glob("*.xml")):
    for suite in ET.parse(p).getroot().iter("testsuite"):
        t += int(suite.get("tests", 0))
        f += int(suite.get("failures", 0)) + int(suite.get("errors", 0))
        s += int(suite.get("skipped", 0))
print(f"total: {t - f - s} passed, {f} failed, {s} skipped")
EOF
    if [ "$failed" -ne 0 ]; then
        log "tests FAILED"
        return 1
    fi
    log "all test lanes passed"
}

main() {
    local cmd="${1:-}"
    case "$cmd" in
        main) setup; run_main ;;
        test) setup; run_tests ;;
        peers) shift; setup; ensure_peers; run_peers "$@" ;;
        -h|--help|help) usage ;;
        *) usage >&2; exit 2 ;;
    esac
}

main "$@"
