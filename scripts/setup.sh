#!/usr/bin/env bash
# One-step setup of a dvstear checkout on Debian 12: apt packages, then the virtual environment
# .venv/ with dvstear installed editable plus its test, dev and ros2 extras (ROS 2 Jazzy's rclpy
# and message packages as PyPI wheels). A lab with a sourced ROS 2 workspace runs
# `ROS2_WHEELS=0 make setup` to use its own rclpy instead.
# Idempotent: it only installs what is missing, and returns in about a second when all is set up.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-/usr/bin/python3}
VENV=${VENV:-.venv}
STAMP="$VENV/.dvstear-installed"
ROS2_WHEELS=${ROS2_WHEELS:-1}
if [[ "$ROS2_WHEELS" == 0 ]]; then EXTRAS=${EXTRAS:-test,dev}; else EXTRAS=${EXTRAS:-test,dev,ros2}; fi

log() { printf '[setup] %s\n' "$*"; }
SETUP_START=$SECONDS

# --- apt packages -----------------------------------------------------------------------------
log "1/4 Debian packages (scripts/apt-packages.txt)"
mapfile -t wanted < <(grep -v '^\s*#' scripts/apt-packages.txt | awk 'NF {print $1}')
missing=()
for pkg in "${wanted[@]}"; do
    status=$(dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null || true)
    [[ "$status" == "install ok installed" ]] || missing+=("$pkg")
done
if ((${#missing[@]})); then
    if [[ $(id -u) -ne 0 ]]; then
        log "missing Debian packages: ${missing[*]}"
        log "run as root, or: sudo apt-get install -y ${missing[*]}"
        exit 1
    fi
    log "installing Debian packages: ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

[[ -x "$PYTHON" ]] || PYTHON=$(command -v python3)

# --- virtual environment --------------------------------------------------------------------
log "2/4 Python environment $VENV"
if [[ ! -x "$VENV/bin/python" ]]; then
    log "creating virtual environment $VENV with $PYTHON"
    "$PYTHON" -m venv "$VENV"
    rm -f "$STAMP"
fi
# Reinstall when the project's dependencies changed since the last install.
if [[ ! -f "$STAMP" || pyproject.toml -nt "$STAMP" || scripts/setup.sh -nt "$STAMP" || "$(cat "$STAMP")" != "$EXTRAS" ]]; then
    log "installing dvstear (editable) with extras [$EXTRAS] (the first time: about 1 GB of wheels)"
    PIPQ=(--quiet --disable-pip-version-check)
    installed=0
    # uv (installed into the environment by pip) installs the same wheels as pip, the same versions
    # (checked package by package against pip's environment), in a fraction of its time: 4 s with
    # its cache warm and 9 s with it empty, against pip's 20-30 s with pip's cache warm.
    # DVSTEAR_INSTALLER=pip, or uv failing, installs with pip alone.
    # uv reads none of pip's configuration: a lab's index or mirror, extra indexes, local wheel
    # folders and constraints are passed on as pip has them (those that exist), and across several
    # indexes uv takes the best version as pip does
    PIPCFG=$("$VENV/bin/python" -m pip config list 2>/dev/null || true)
    # an option's value as pip sees it: its environment variable, else the install or global section
    pipcfg() {
        local v
        for scope in ":env:" install global; do
            v=$(sed -n "s/^${scope}\.$1='\(.*\)'\$/\1/p" <<< "$PIPCFG" | tail -n 1)
            if [[ -n "$v" ]]; then printf '%s\n' "$v"; return; fi
        done
    }
    usable() { [[ "$1" != file://* && "$1" != /* ]] || [[ -e "${1#file://}" ]]; }
    UVARGS=(--quiet --python "$VENV/bin/python")
    index=$(pipcfg index-url)
    if [[ -n "$index" ]]; then UVARGS+=(--index-url "$index"); fi
    extra=0
    for u in $(pipcfg extra-index-url); do
        if usable "$u"; then UVARGS+=(--extra-index-url "$u"); extra=1; fi
    done
    if [[ $extra == 1 ]]; then UVARGS+=(--index-strategy unsafe-best-match); fi
    for u in $(pipcfg find-links); do if usable "$u"; then UVARGS+=(--find-links "$u"); fi; done
    for c in $(pipcfg constraint); do if [[ -f "$c" ]]; then UVARGS+=(--constraint "$c"); fi; done
    if [[ "${DVSTEAR_INSTALLER:-uv}" == uv ]] && "$VENV/bin/python" -m pip install "${PIPQ[@]}" uv; then
        if "$VENV/bin/uv" pip install "${UVARGS[@]}" --upgrade pip \
            && "$VENV/bin/uv" pip install "${UVARGS[@]}" -e ".[$EXTRAS]"; then
            installed=1
        else
            log "uv could not install the environment: pip instead"
        fi
    fi
    if [[ $installed == 0 ]]; then
        "$VENV/bin/python" -m pip install "${PIPQ[@]}" --upgrade pip
        # --no-compile: the bytecode is compiled below, on every core
        "$VENV/bin/python" -m pip install "${PIPQ[@]}" --no-compile -e ".[$EXTRAS]"
    fi
    echo "$EXTRAS" > "$STAMP"
    rm -f "$VENV/.dvstear-bytecode"
fi
# The bytecode of the environment's modules, compiled once on every core (pip's own compiling is
# single-threaded) without the packages' test suites. Not left to the first import: where
# PYTHONDONTWRITEBYTECODE is set (as on many CI images) nothing would ever write it, and every one
# of the suite's hundreds of Python processes compiled numpy, scipy, OpenCV's and Dask's modules
# again (1.4 s a process: 40 s of a 5-minute suite). The project's own modules likewise (only
# those changed since are compiled again).
if [[ ! -f "$VENV/.dvstear-bytecode" ]]; then
    log "compiling the environment's modules to bytecode"
    SITE=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
    "$VENV/bin/python" -m compileall -q -j 0 -x '/site-packages/.+/(tests?|testing)/' "$SITE" >/dev/null || true
    touch "$VENV/.dvstear-bytecode"
fi
"$VENV/bin/python" -m compileall -q -j 0 src >/dev/null || true

log "3/4 compositing kernel"
# --- compiled compositing kernel (optional: without it compositing uses OpenCV, at half the speed)
KSRC=src/dvstear/render/csrc/composite.c
KLIB=src/dvstear/render/_composite.so
if [[ ! -f "$KLIB" || "$KSRC" -nt "$KLIB" ]]; then
    CC=${CC:-cc}
    if command -v "$CC" >/dev/null; then
        cflags=(-O3 -fPIC -shared)
        [[ $(uname -m) == x86_64 ]] && cflags+=(-mssse3)
        log "compiling the compositing kernel $KLIB"
        "$CC" "${cflags[@]}" -o "$KLIB" "$KSRC" || log "the kernel did not compile: compositing uses OpenCV"
    else
        log "no C compiler ($CC): compositing uses OpenCV (install gcc for twice the speed)"
    fi
fi

log "4/4 Debian's ROS 1 packages in the environment"
# --- Debian's ROS 1 packages, visible from the venv (appended: the venv's own packages win) ------
PTH=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')/dvstear-debian-ros1.pth
if [[ -d /usr/lib/python3/dist-packages && ! -f "$PTH" ]]; then
    echo "import sys; p = '/usr/lib/python3/dist-packages'; p in sys.path or sys.path.append(p)" > "$PTH"
fi
log "ready ($((SECONDS - SETUP_START)) s)"
