"""How well the reference rig reproduces MakeHuman's expression units, for both weight sources.

    python bench/reference_fit.py

For each expression unit (caucasian, african, asian): move every FP by its anchor's motion under the
unit, skin (translation-only LBS), and compare with the unit's true vertex motion (METRICS.md):
the share of motion wrong, and the max vertex error over the IOD. Columns: (a) MakeHuman's face
bones mapped to the nearest FP, (b) weights fitted to the units (the shipped rig keeps the better).
Also prints the same figures for the shipped rig file, to show it is the one that was built.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run as a script from anywhere

from rigging.reference import load_reference  # noqa: E402
from tools import build_reference as br  # noqa: E402
from tools import makehuman as mh  # noqa: E402


def main() -> int:
    t0 = time.perf_counter()
    rig, info = br.build()
    print(br.format_table(info["names"], info["tables"]))
    shipped = load_reference()
    names, disp = br.expression_units(shipped.vertex_ids, len(mh.base_mesh().vertices))
    fp_disp = br.fp_displacements(disp, shipped.faces, shipped.fp_triangles, shipped.fp_barycentric)
    table = br.unit_table(shipped.dense_weights(), disp, fp_disp, shipped.iod)
    print(
        f"\nshipped rigging/data/reference.glb ({shipped.extras.get('weights_source')}): "
        f"median share of motion wrong {np.median(table[:, 0]):.3f}, "
        f"median max error {np.median(table[:, 1]):.3f} IOD over {len(names)} units"
    )
    print(f"target: median share of motion wrong <= 0.200; kept: {info['best']}; {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
