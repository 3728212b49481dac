#!/usr/bin/env bash
# One-shot, idempotent set-up of imap on a fresh Debian 12/13 machine (run as root, or with sudo).
#   1. system packages: Mesa lavapipe >= 24.3 (SAPIEN's CPU Vulkan renderer) and libusb (Open3D)
#   2. a virtual environment in .venv with torch==2.13.0 (CPU) installed first, then imap, pinned
#      (scripts/lean_install.py: headless OpenCV, no Open3D notebook extras)
# A second call checks each step and skips it, so it returns in a few seconds.
#
# Usage: bash scripts/bootstrap.sh [--dist]
#   --dist (or IMAP_EXTRAS=dist): also install the optional `dist` extra — Ray and Hydra's submitit
#   launcher, for distributed collection / evaluation and cluster sweeps (docs/scaling.md). Every node
#   of a Ray cluster needs it. IMAP_EXTRAS takes a comma-separated list of extras; IMAP_VENV moves the venv.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
VENV=${IMAP_VENV:-$ROOT/.venv}
PY=${PYTHON:-python3}
EXTRAS=${IMAP_EXTRAS:-}
log() { printf '[bootstrap] %s\n' "$*" >&2; }
for arg in "$@"; do
  case "$arg" in
    --dist) EXTRAS="${EXTRAS:+$EXTRAS,}dist" ;;
    -h|--help) sed -n '2,10p' "$0"; exit 0 ;;
    *) log "unknown argument $arg (allowed: --dist)"; exit 2 ;;
  esac
done
EXTRAS="dev${EXTRAS:+,$EXTRAS}"

SUDO=""
if [ "$(id -u)" != 0 ]; then SUDO="sudo"; fi

# --- 1. system packages --------------------------------------------------------------------
mesa_version() {  # prints the installed mesa-vulkan-drivers version, or nothing
  dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || true
}
mesa_ok() {
  local v; v=$(mesa_version)
  [ -n "$v" ] && dpkg --compare-versions "$v" ge 24.3
}
need_apt=()
mesa_ok || need_apt+=(mesa-vulkan-drivers)
dpkg-query -W -f='${Status}' libusb-1.0-0 2>/dev/null | grep -q "ok installed" || need_apt+=(libusb-1.0-0)
dpkg-query -W -f='${Status}' libvulkan1 2>/dev/null | grep -q "ok installed" || need_apt+=(libvulkan1)
dpkg-query -W -f='${Status}' libgl1 2>/dev/null | grep -q "ok installed" || need_apt+=(libgl1)
dpkg-query -W -f='${Status}' libgomp1 2>/dev/null | grep -q "ok installed" || need_apt+=(libgomp1)
if [ ${#need_apt[@]} -gt 0 ]; then
  if ! command -v apt-get >/dev/null; then
    log "missing system packages (${need_apt[*]}) and no apt-get: install Mesa lavapipe >= 24.3 and libusb-1.0 by hand"; exit 1
  fi
  . /etc/os-release
  export DEBIAN_FRONTEND=noninteractive
  if [ "${VERSION_CODENAME:-}" = bookworm ] && ! mesa_ok; then
    # Debian 12 ships Mesa 22.3, whose lavapipe lacks VK_KHR_external_semaphore_fd that SAPIEN needs.
    if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
      log "adding the bookworm-backports suite (Mesa 25 for lavapipe)"
      echo "deb http://deb.debian.org/debian bookworm-backports main" | $SUDO tee /etc/apt/sources.list.d/imap-backports.list >/dev/null
    fi
    log "apt-get install ${need_apt[*]}"
    $SUDO apt-get update -qq
    $SUDO apt-get install -y -qq --no-install-recommends -t bookworm-backports mesa-vulkan-drivers >/dev/null
    rest=(); for p in "${need_apt[@]}"; do [ "$p" = mesa-vulkan-drivers ] || rest+=("$p"); done
    [ ${#rest[@]} -eq 0 ] || $SUDO apt-get install -y -qq --no-install-recommends "${rest[@]}" >/dev/null
  else
    log "apt-get install ${need_apt[*]}"
    $SUDO apt-get update -qq
    $SUDO apt-get install -y -qq --no-install-recommends "${need_apt[@]}" >/dev/null
  fi
  mesa_ok || { log "mesa-vulkan-drivers $(mesa_version) is older than 24.3: SAPIEN cannot render on the CPU"; exit 1; }
fi

# --- 2. python environment -----------------------------------------------------------------
if [ ! -x "$VENV/bin/python" ]; then
  log "creating $VENV"
  "$PY" -m venv "$VENV"
  "$VENV/bin/python" -m pip install -q --upgrade pip
fi
VPY="$VENV/bin/python"
# torch first, pinned: an unpinned torch pulled in by torchrl would take a multi-GB CUDA build.
if ! "$VPY" -c "import torch, sys; sys.exit(0 if torch.__version__.startswith('2.13.0') else 1)" 2>/dev/null; then
  log "installing torch==2.13.0 (CPU)"
  "$VPY" -m pip install -q torch==2.13.0
fi
# Reinstall the package only when its dependency list or the extras asked for changed.
stamp="$VENV/.imap-installed"
want="$(cat pyproject.toml scripts/lean_install.py | sha256sum | cut -d' ' -f1) [$EXTRAS]"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ] || ! "$VPY" -c "import imap" 2>/dev/null; then
  log "installing imap[$EXTRAS] and its pinned dependencies"
  # an older venv holds the CUDA `open3d` build: both own site-packages/open3d, so remove it first
  if "$VPY" -m pip show -q open3d >/dev/null 2>&1; then
    log "replacing open3d (CUDA build) with open3d-cpu"
    "$VPY" -m pip uninstall -q -y open3d
    "$VPY" -m pip install -q --force-reinstall --no-deps open3d-cpu==0.20.0
  fi
  # the distribution was called "imap" before it became imap-mapping (PyPI's imap is another project)
  if "$VPY" -m pip show -q imap >/dev/null 2>&1; then "$VPY" -m pip uninstall -q -y imap; fi
  # pip's resolution, less SAPIEN's GUI build of OpenCV (the headless one instead) and Open3D's
  # notebook extras, installed with --no-deps (scripts/lean_install.py says why each is safe)
  "$VPY" scripts/lean_install.py "$EXTRAS"
  echo "$want" > "$stamp"
fi
log "ready: $VENV"
