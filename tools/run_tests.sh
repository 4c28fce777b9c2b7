#!/usr/bin/env bash
# The test command (README): the whole suite with EGL, then the GL tests again with OSMesa.
set -euo pipefail
cd "$(dirname "$0")/.."
export QT_QPA_PLATFORM="${QT_QPA_PLATFORM:-offscreen}"
EASYRIG_GL=egl python3 -m pytest -q -p no:cacheprovider "$@"
EASYRIG_GL=osmesa python3 -m pytest -q -p no:cacheprovider -m gl "$@"
