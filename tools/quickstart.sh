#!/usr/bin/env bash
# Quick start: install everything, then run the main job — rig the built-in sample face (a
# MakeHuman variant the reference has never seen, in centimetres, with its own triangulation)
# and print where the rig went and how close its feature points landed to the true ones.
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/install_deps.sh
out="${1:-$PWD/sample_rig.glb}"
easyrig rig --sample -o "$out" --report "${out%.glb}.report.json"
python3 - "$out" <<'PY'
import json, sys
import numpy as np
from rigging.reference import SAMPLE_TRUTH_PATH
from rigging.rigfile import read_rig
from rigging.rig import FP_NAMES
rig = read_rig(sys.argv[1])
truth = json.loads(SAMPLE_TRUTH_PATH.read_text())["feature_points"]
true = np.array([truth[n] for n in FP_NAMES])
iod = np.linalg.norm(true[FP_NAMES.index("eye_outer_l")] - true[FP_NAMES.index("eye_outer_r")])
err = np.linalg.norm(rig.fp_positions - true, axis=1).mean() / iod
print(f"the rig is in {sys.argv[1]}; mean FP error against the sample's true FPs: {100 * err:.1f} % of the IOD")
PY
