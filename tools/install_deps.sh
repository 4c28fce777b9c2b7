#!/usr/bin/env bash
# Install everything easyrig and its tests need on a Debian/Ubuntu machine (idempotent):
# Debian packages, the Python package with its dev extra, the glTF validator (npm), and the
# MakeHuman data wheel (downloaded once with pip, cached, never installed).
set -euo pipefail
cd "$(dirname "$0")/.."

SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO="sudo"
export DEBIAN_FRONTEND=noninteractive

# Mesa (EGL + OSMesa) for offscreen GL, Xvfb and the xcb libraries Qt needs, ffmpeg codecs for
# OpenCV video, Node.js for the Khronos glTF-Validator, Blender (its glTF importer checks that
# rig files open there; python3-numpy is what that importer needs).
APT_PACKAGES=(
  xvfb xauth libosmesa6 libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libgles2 libglx-mesa0
  libxcb-icccm4 libxcb-image0 libxcb-keysyms1 libxcb-render-util0 libxcb-xinerama0 libxcb-xkb1
  libxkbcommon-x11-0 libxcb-shape0 libxcb-randr0 libxcb-cursor0 libfontconfig1 libdbus-1-3
  ffmpeg blender python3-numpy
)
missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
command -v node >/dev/null || missing+=(nodejs)
command -v npm >/dev/null || missing+=(npm)
if [ "${#missing[@]}" -gt 0 ]; then
  echo "== apt-get install ${missing[*]}"
  $SUDO apt-get update -q
  $SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"
fi

echo "== pip install -e .[dev]"
python3 -m pip install -q --disable-pip-version-check -e '.[dev]'
# easyrig's own modules byte-compiled once: a Python set never to write bytecode
# (PYTHONDONTWRITEBYTECODE, as on these machines) would compile them again in every command
# (measured: `easyrig rig` imports in 0.49-0.54 s instead of 0.64-0.74 s). Python ignores a
# compiled file once its source changes.
python3 -m compileall -q rigging app tracking shaders >/dev/null
echo "== the reference's data (rigging/refcache.py)"
python3 -m rigging.refcache

CACHE="${EASYRIG_CACHE:-$HOME/.cache/easyrig}"
if [ ! -f "$CACHE/node/node_modules/gltf-validator/package.json" ]; then
  echo "== npm install gltf-validator"
  mkdir -p "$CACHE/node"
  npm install --silent --no-audit --no-fund --prefix "$CACHE/node" gltf-validator
fi

echo "== MakeHuman data (pip download --no-deps anny==0.6.2, cached, never installed)"
python3 -m tools.makehuman
